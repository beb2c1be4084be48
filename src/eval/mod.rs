//! Comparing nets: the paper's convergence tables over training runs
//! (`compare`), and offline errors of one checkpoint on held-out runs
//! (`offline`). Closed-loop driving lives in `sim::closed_loop`.

pub mod claims;
pub mod closed;
pub mod compare;
pub mod offline;
