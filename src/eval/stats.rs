//! Figures over seeds: the mean and sample standard deviation of what
//! exists, and how that is written.

use std::fmt::Write as _;

use serde::Serialize;

/// Mean and sample standard deviation of the figures that exist, and how many do.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    pub mean: Option<f64>,
    pub std: Option<f64>,
    pub n: usize,
    pub of: usize,
}

pub fn cell(values: &[Option<f64>]) -> Cell {
    let v: Vec<f64> = values.iter().flatten().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    let mean = (n > 0).then(|| v.iter().sum::<f64>() / n as f64);
    let std = (n > 1).then(|| {
        let m = mean.unwrap_or(0.0);
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    });
    Cell { mean, std, n, of: values.len() }
}

/// A cell times `scale`, with `digits` decimals and a unit after each figure.
pub fn fmt_scaled(c: &Cell, scale: f64, digits: usize, unit: &str) -> String {
    let Some(m) = c.mean else { return "missing".into() };
    let mut s = format!("{:.digits$}{unit}", m * scale);
    if let Some(sd) = c.std {
        let _ = write!(s, " ± {:.digits$}{unit}", sd * scale);
    }
    if c.n < c.of {
        let _ = write!(s, " ({}/{})", c.n, c.of);
    }
    s
}

pub(super) fn fmt_cell(c: &Cell, digits: usize) -> String {
    let Some(m) = c.mean else { return "missing".into() };
    let mut s = format!("{m:.digits$}");
    if let Some(sd) = c.std {
        let _ = write!(s, " ± {sd:.digits$}");
    }
    if c.n < c.of {
        let _ = write!(s, " ({}/{})", c.n, c.of);
    }
    s
}

/// The median of `v` (0 for none): a training's rate over its epochs, so
/// that one epoch stretched by a pause (a paused process, a suspended
/// machine) does not move it.
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return 0.0;
    }
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 { s[m] } else { (s[m - 1] + s[m]) / 2.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_ignores_one_paused_epoch() {
        assert_eq!(median(&[]), 0.0);
        assert_eq!(median(&[50.0, 52.0, 0.5]), 50.0);
        assert_eq!(median(&[50.0, 54.0, 0.5, 60.0]), 52.0);
    }

    #[test]
    fn cells_average_what_exists_and_say_how_much_does() {
        // Hand-computed: mean of 1, 2, 4 = 7/3; sample variance = ((4/3)^2 + (1/3)^2 + (5/3)^2) / 2 = 7/3.
        let c = cell(&[Some(1.0), None, Some(2.0), Some(4.0)]);
        assert!((c.mean.unwrap() - 7.0 / 3.0).abs() < 1e-12);
        assert!((c.std.unwrap() - (7.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!((c.n, c.of), (3, 4));
        assert_eq!(fmt_cell(&c, 2), "2.33 ± 1.53 (3/4)");
        let one = cell(&[Some(0.5)]);
        assert_eq!((one.std, fmt_cell(&one, 3)), (None, "0.500".to_string()));
        assert_eq!(fmt_cell(&cell(&[None, None]), 3), "missing");
    }
}
