//! The comparison written out: the paper's Tables 1 and 2 with its own
//! figures underneath, as text for the terminal and Markdown for report.md.

use std::fmt::Write as _;

use super::compare::{METRICS, Metric, Report};
use super::stats::fmt_cell;

/// The paper's figures (real RC-car data), for the report: FCN, SqueezeFCN, F-RFCN, Nvidia*.
const PAPER_FULL: [[f64; 4]; 6] = [
    [0.972, 0.974, 0.975, 0.984],
    [1.009, 1.015, 1.029, 1.014],
    [1.018, 1.020, 1.124, 1.014],
    [1.037, 1.055, 1.024, 1.024],
    [0.0061, 0.0062, 0.0064, 0.0076],
    [102.0, 102.0, 89.0, 96.0],
];
const PAPER_SPARSE: [[f64; 4]; 6] = [
    [0.985, 0.979, 0.825, 0.988],
    [1.048, 1.051, 1.008, 1.007],
    [1.032, 1.026, 1.096, 1.033],
    [1.136, 1.120, 1.019, 1.037],
    [0.013, 0.009, 0.0077, 0.009],
    [310.0, 229.0, 24.0, 233.0],
];

fn paper_column(name: &str) -> Option<usize> {
    ["fcn", "squeezefcn", "frfcn", "nvidia"].iter().position(|n| *n == name)
}

/// Row `m` of the report as formatted cells in model order, with the best one flagged.
fn row(r: &Report, m: &Metric) -> Vec<(String, bool)> {
    let best = r.best.get(m.key);
    r.models
        .iter()
        .map(|n| {
            let v = r.table.get(m.key).and_then(|t| t.get(n)).map_or("missing".to_string(), |c| fmt_cell(c, m.digits));
            (v, best == Some(n))
        })
        .collect()
}

/// The paper's figure for row `i` (the first six metrics) of net `n`, formatted.
fn paper_cell(r: &Report, i: usize, n: &str) -> String {
    let paper = if r.sparse.is_some() { &PAPER_SPARSE } else { &PAPER_FULL };
    let digits = match i {
        4 => 4,
        5 => 0,
        _ => 3,
    };
    paper_column(n).map_or("-".to_string(), |c| format!("{:.digits$}", paper[i][c]))
}

fn baseline_row(r: &Report) -> Vec<String> {
    r.models.iter().map(|n| r.mean_baseline_loss.get(n).map_or("missing".into(), |c| fmt_cell(c, 5))).collect()
}

fn not_learned_line(r: &Report) -> Option<String> {
    if r.not_learned.is_empty() {
        return None;
    }
    Some(format!(
        "{} never beat predicting the training mean (min l >= mean-pred. l): no learning to measure, so its epochs and rates are not marked best; train longer or on more data",
        r.not_learned.join(", ")
    ))
}

/// The comparison as plain text for the terminal; `*` marks the best (lowest) figure.
pub fn render_text(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\n{}: {} epochs of {}, seed(s) {}, on {}{}",
        r.paper_table,
        r.epochs,
        r.samples_per_epoch,
        r.seeds.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(","),
        r.data,
        r.sparse.map_or(String::new(), |f| format!(", sparse {f}"))
    );
    let w = 22;
    let _ = write!(s, "  {:<14}", "");
    for n in &r.models {
        let _ = write!(s, " {n:>w$}");
    }
    s.push('\n');
    for m in METRICS {
        let _ = write!(s, "  {:<14}", m.label);
        for (v, best) in row(r, m) {
            let v = if best { format!("{v}*") } else { v };
            let _ = write!(s, " {v:>w$}");
        }
        s.push('\n');
    }
    let _ = write!(s, "  {:<14}", "mean-pred. l");
    for v in baseline_row(r) {
        let _ = write!(s, " {v:>w$}");
    }
    s.push('\n');
    if let Some(w) = not_learned_line(r) {
        let _ = writeln!(s, "  ! {w}");
    }
    let _ = writeln!(s, "  * lowest (best) figure. The paper's {} on real data:", r.paper_table);
    for (i, m) in METRICS.iter().take(6).enumerate() {
        let _ = write!(s, "  {:<14}", m.label);
        for n in &r.models {
            let _ = write!(s, " {:>w$}", paper_cell(r, i, n));
        }
        s.push('\n');
    }
    if let Some(t) = &r.closed_loop {
        s.push_str(&super::closed::render_text(t));
    }
    s
}

/// A count over the runs: one figure, or "lo-hi" where the seeds' splits
/// differ (each seed draws its own validation runs).
fn span(r: &Report, f: fn(&super::result::TrainingResult) -> usize) -> String {
    let lo = r.runs.iter().map(f).min().unwrap_or(0);
    let hi = r.runs.iter().map(f).max().unwrap_or(0);
    if lo == hi { lo.to_string() } else { format!("{lo}-{hi}") }
}

/// The comparison as Markdown, the best figure of each row in bold.
pub fn render_markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# drive eval: {}\n", r.paper_table);
    let _ = writeln!(s, "Command: `{}`\n", r.command);
    let _ = writeln!(
        s,
        "Protocol: {} epochs of {} each, seed(s) {}, data: {}{}. {} training runs ({} windows with flips in the pool), {} validation runs ({} validation samples). \
         Rates follow the paper's section 6.1 (docs/train.md): r and sigma_r from the first epoch s with l_s <= 2 l* to the minimum, r_div and sigma_r,div after it.\n",
        r.epochs,
        r.samples_per_epoch,
        r.seeds.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", "),
        r.data,
        r.sparse.map_or(String::new(), |f| format!(", sparse sampling {f} (a fixed {}% of the training windows)", f * 100.0)),
        span(r, |x| x.train_runs),
        span(r, |x| x.train_pool),
        span(r, |x| x.val_runs),
        span(r, |x| x.val_samples),
    );
    let _ = writeln!(s, "| | {} |", r.models.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(r.models.len()));
    for m in METRICS {
        let vals: Vec<String> = row(r, m).into_iter().map(|(v, best)| if best { format!("**{v}**") } else { v }).collect();
        let _ = writeln!(s, "| {} | {} |", m.label, vals.join(" | "));
    }
    let _ = writeln!(s, "| mean-prediction l | {} |", baseline_row(r).join(" | "));
    if let Some(w) = not_learned_line(r) {
        let _ = writeln!(s, "\n**{w}**");
    }
    let _ = writeln!(s, "\nBold: the lowest figure of the row (lower is better for all of them). With several seeds: mean ± sample standard deviation; \"(k/n)\": only k of n seeds had that figure (a rate is missing when there are too few epochs before or after the minimum). \"mean-prediction l\" is the validation loss of always predicting the training mean.\n");
    let _ = writeln!(s, "The paper's {} (real RC-car data, 1.4 TB):\n", r.paper_table);
    let _ = writeln!(s, "| | {} |", r.models.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(r.models.len()));
    for (i, m) in METRICS.iter().take(6).enumerate() {
        let vals: Vec<String> = r.models.iter().map(|n| paper_cell(r, i, n)).collect();
        let _ = writeln!(s, "| {} | {} |", m.label, vals.join(" | "));
    }
    if let Some(t) = &r.closed_loop {
        let _ = writeln!(s, "\n## Table 3: closed loop\n\n{}", super::closed::render_markdown(t));
    }
    let _ = writeln!(s, "\n![validation loss by epoch](loss.png)\n\n## Runs\n");
    if r.seeds.len() > 1 {
        let picks: Vec<String> = r.models.iter().filter_map(|n| r.representative.get(n).map(|k| format!("{n} seed {k}"))).collect();
        let _ = writeln!(s, "Closest to the mean minimum loss over seeds (the runs to ship as reference nets): {}.\n", picks.join(", "));
    }
    let _ = writeln!(s, "| net | seed | folder | epochs | stopped by | wall time | training samples/s (median epoch) | reused |");
    let _ = writeln!(s, "|---|---:|---|---:|---|---:|---:|---|");
    for x in &r.runs {
        let _ = writeln!(
            s,
            "| {} | {} | `{}` | {} | {} | {:.1} min | {:.1} | {} |",
            x.model,
            x.seed,
            x.dir,
            x.epochs_trained,
            if x.stopped.is_empty() { "-" } else { &x.stopped },
            x.wall_s / 60.0,
            x.samples_per_s,
            if x.reused { "yes" } else { "no" }
        );
    }
    s
}

/// The report of `drive eval --tables`: the claims' verdicts first, then
/// the full-sampling report (Tables 1 and 3) and the sparse one (Table 2),
/// their headings one level down and their plots linked in their folders.
/// `earlier`: the verdicts at fewer seeds (their label and claims), kept
/// beside the current ones with what changed.
pub fn render_tables_markdown(command: &str, full: &Report, sparse: &Report, claims: &[super::claims::Claim], earlier: Option<(&str, &[super::claims::Claim])>) -> String {
    let demote = |md: String, dir: &str| -> String {
        md.lines()
            .filter(|l| !l.starts_with("Command: "))
            .map(|l| if l.starts_with('#') { format!("#{l}") } else { l.replace("](loss.png)", &format!("]({dir}/loss.png)")) })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let mut s = String::new();
    let _ = writeln!(s, "# drive eval: the paper's Tables 1, 2 and 3\n\nCommand: `{command}`\n\n## The paper's claims\n");
    s.push_str(&super::claims::render_markdown(claims));
    if let Some((label, before)) = earlier {
        let _ = writeln!(s, "\nWhat changed from {label}:\n\n{}", super::claims::render_changes(before, claims, label));
        let _ = writeln!(s, "### The verdicts at {label}\n\nThe same rule on those seeds' runs only.\n");
        s.push_str(&super::claims::render_markdown(before));
    }
    let _ = writeln!(s, "\n{}\n\n{}", demote(render_markdown(full), "full"), demote(render_markdown(sparse), "sparse"));
    s
}

