//! The paper's claims, checked against the tables over seeds. Each claim
//! compares two nets' per-seed figures with a t statistic against the
//! two-sided 5% critical value: the claimed direction and significant is
//! "reproduced", the opposite direction and significant is "not
//! reproduced", anything else (or a single seed) is "not distinguishable".
//!
//! The seed draws the run split, so the nets of one seed share their
//! validation runs, and the seeds' validation sets differ in difficulty
//! (predicting the mean scores 0.00232 at seed 1 and 0.00324 at seed 2 of
//! the tables' large set). Where both nets ran the same seeds the test is
//! therefore paired: the t of the per-seed differences, n - 1 degrees of
//! freedom, so a split's difficulty cancels. Otherwise it is Welch's t at
//! n_a + n_b - 2. Three seeds is little; the verdicts say so rather than
//! read noise as a result.

use std::fmt::Write as _;

use serde::Serialize;

use super::compare::Report;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Reproduced,
    NotReproduced,
    NotDistinguishable,
}

impl Verdict {
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Reproduced => "reproduced",
            Verdict::NotReproduced => "not reproduced",
            Verdict::NotDistinguishable => "not distinguishable",
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Claim {
    pub table: String,
    pub claim: String,
    pub paper: String,
    /// Both nets' figures here: mean ± sd (seeds).
    pub here: String,
    pub t: Option<f64>,
    /// The test behind `t`; none with a single seed.
    pub test: Option<Test>,
    pub verdict: Verdict,
    /// Why, when the verdict needs more than the t statistic (an order of magnitude).
    pub note: String,
}

/// Two-sided 5% critical values of Student's t for 1..=10 degrees of freedom.
const T_CRIT: [f64; 10] = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228];

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// Which test `compare` used, and its degrees of freedom.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Test {
    pub kind: TestKind,
    pub df: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TestKind {
    /// The per-seed differences, seeds - 1 degrees of freedom.
    Paired,
    /// Welch's t, seeds of both nets - 2 degrees of freedom.
    Welch,
}

impl Test {
    fn paired(df: usize) -> Test {
        Test { kind: TestKind::Paired, df }
    }
    fn welch(df: usize) -> Test {
        Test { kind: TestKind::Welch, df }
    }
}

/// Tests "a is lower than b" (`lower = true`) or "a is higher than b" on
/// per-seed figures `(seed, value)`: paired when both have the same seeds.
pub fn compare(a: &[(u64, f64)], b: &[(u64, f64)], lower: bool) -> (Verdict, Option<f64>, Option<Test>) {
    if a.len() < 2 || b.len() < 2 {
        return (Verdict::NotDistinguishable, None, None);
    }
    let sign = if lower { 1.0 } else { -1.0 };
    let mut sa: Vec<u64> = a.iter().map(|x| x.0).collect();
    let mut sb: Vec<u64> = b.iter().map(|x| x.0).collect();
    sa.sort_unstable();
    sb.sort_unstable();
    let distinct = sa.windows(2).all(|w| w[0] != w[1]);
    let (diff, se, test) = if sa == sb && distinct {
        let d: Vec<f64> = a.iter().map(|(s, va)| sign * (b.iter().find(|x| x.0 == *s).expect("same seeds").1 - va)).collect();
        let (md, sd) = mean_sd(&d);
        (md, sd / (d.len() as f64).sqrt(), Test::paired(d.len() - 1))
    } else {
        let va: Vec<f64> = a.iter().map(|x| x.1).collect();
        let vb: Vec<f64> = b.iter().map(|x| x.1).collect();
        let (ma, sda) = mean_sd(&va);
        let (mb, sdb) = mean_sd(&vb);
        let se = (sda * sda / va.len() as f64 + sdb * sdb / vb.len() as f64).sqrt();
        (sign * (mb - ma), se, Test::welch(va.len() + vb.len() - 2))
    };
    let t = if se > 0.0 {
        diff / se
    } else if diff == 0.0 {
        0.0
    } else {
        diff.signum() * f64::INFINITY
    };
    let crit = T_CRIT.get(test.df - 1).copied().unwrap_or(2.0);
    let v = if t > crit {
        Verdict::Reproduced
    } else if t < -crit {
        Verdict::NotReproduced
    } else {
        Verdict::NotDistinguishable
    };
    (v, Some(t), Some(test))
}

fn fmt(v: &[(u64, f64)], digits: usize, unit: &str) -> String {
    if v.is_empty() {
        return "missing".into();
    }
    let (m, s) = mean_sd(&v.iter().map(|x| x.1).collect::<Vec<_>>());
    if v.len() > 1 { format!("{m:.digits$}{unit} ± {s:.digits$}{unit}") } else { format!("{m:.digits$}{unit}") }
}

/// A net's per-seed figure from a report, where every seed has it.
fn per_seed(r: &Report, net: &str, f: fn(&super::result::TrainingResult) -> Option<f64>) -> Vec<(u64, f64)> {
    r.runs.iter().filter(|x| x.model == net).filter_map(|x| f(x).map(|v| (x.seed, v))).collect()
}

struct Spec<'a> {
    table: &'a str,
    claim: String,
    paper: &'a str,
    a: (&'a str, Vec<(u64, f64)>),
    b: (&'a str, Vec<(u64, f64)>),
    lower: bool,
    digits: usize,
    unit: &'a str,
}

fn claim(s: Spec) -> Option<Claim> {
    if s.a.1.is_empty() || s.b.1.is_empty() {
        return None;
    }
    let (verdict, t, test) = compare(&s.a.1, &s.b.1, s.lower);
    Some(Claim {
        table: s.table.into(),
        claim: s.claim,
        paper: s.paper.into(),
        here: format!("{} {} vs {} {} ({} and {} seeds)", s.a.0, fmt(&s.a.1, s.digits, s.unit), s.b.0, fmt(&s.b.1, s.digits, s.unit), s.a.1.len(), s.b.1.len()),
        t,
        test,
        verdict,
        note: String::new(),
    })
}

const NAMES: [(&str, &str); 4] = [("fcn", "FCN"), ("squeezefcn", "SqueezeFCN"), ("frfcn", "F-RFCN"), ("nvidia", "Nvidia*")];

fn pretty(n: &str) -> &str {
    NAMES.iter().find(|(k, _)| *k == n).map_or(n, |(_, p)| p)
}

/// `net`'s minimum validation loss against Nvidia*'s, seed by seed; `lower`:
/// the paper says `net`'s is the lower one.
fn loss_vs_nvidia(table: &'static str, r: &Report, net: &str, claim_text: String, paper: &'static str, lower: bool) -> Option<Claim> {
    let min_loss = |r: &super::result::TrainingResult| r.conv.min_loss;
    claim(Spec {
        table,
        claim: claim_text,
        paper,
        a: (pretty(net), per_seed(r, net, min_loss)),
        b: ("Nvidia*", per_seed(r, "nvidia", min_loss)),
        lower,
        digits: 5,
        unit: "",
    })
}

/// F-RFCN's epochs to its minimum against Nvidia*'s. A run whose minimum
/// never beat predicting the training mean has not converged but not begun,
/// and its "epoch of the minimum" says nothing: such seeds are left out and
/// named in the note (with none left, there is nothing to compare).
/// `min_ratio`: the claim is of a factor (Table 2's order of magnitude):
/// fewer epochs by less than it is not the claim reproduced.
fn epochs_claim(table: &'static str, r: &Report, claim_text: &str, paper: &'static str, min_ratio: Option<f64>) -> Option<Claim> {
    let min_epoch = |net: &str| -> (Vec<(u64, f64)>, Vec<u64>) {
        let runs: Vec<_> = r.runs.iter().filter(|x| x.model == net).collect();
        let kept = runs.iter().filter(|x| x.learned()).filter_map(|x| x.conv.min_epoch.map(|e| (x.seed, e as f64))).collect();
        (kept, runs.iter().filter(|x| !x.learned()).map(|x| x.seed).collect())
    };
    let (a, a_out) = min_epoch("frfcn");
    let (b, b_out) = min_epoch("nvidia");
    if a.is_empty() && a_out.is_empty() || b.is_empty() && b_out.is_empty() {
        return None;
    }
    let mut notes = Vec::new();
    for (name, out) in [("F-RFCN", &a_out), ("Nvidia*", &b_out)] {
        if !out.is_empty() {
            let seeds: Vec<String> = out.iter().map(u64::to_string).collect();
            notes.push(format!("{name} never beat predicting the training mean at seed {}, left out", seeds.join(", ")));
        }
    }
    let mut c = if a.is_empty() || b.is_empty() {
        Claim {
            table: table.into(),
            claim: claim_text.into(),
            paper: paper.into(),
            here: format!("F-RFCN {} vs Nvidia* {} ({} and {} seeds)", fmt(&a, 1, ""), fmt(&b, 1, ""), a.len(), b.len()),
            t: None,
            test: None,
            verdict: Verdict::NotDistinguishable,
            note: String::new(),
        }
    } else {
        claim(Spec { table, claim: claim_text.into(), paper, a: ("F-RFCN", a.clone()), b: ("Nvidia*", b.clone()), lower: true, digits: 1, unit: "" })?
    };
    if let (Some(min), false, false) = (min_ratio, a.is_empty(), b.is_empty()) {
        let mean = |v: &[(u64, f64)]| mean_sd(&v.iter().map(|x| x.1).collect::<Vec<_>>()).0;
        let ratio = mean(&b) / mean(&a).max(1e-9);
        notes.insert(0, format!("Nvidia* / F-RFCN epochs: {ratio:.1}x"));
        if c.verdict == Verdict::Reproduced && ratio < min {
            c.verdict = Verdict::NotReproduced;
            notes.insert(1, format!("faster, but not by the claimed factor (taken as {min}x or more)"));
        }
    }
    c.note = notes.join("; ");
    Some(c)
}

/// The paper's claims that the reports can test.
pub fn check(full: Option<&Report>, sparse: Option<&Report>) -> Vec<Claim> {
    let mut out = Vec::new();
    if let Some(f) = full {
        let paper = [("fcn", "0.0061 vs 0.0076"), ("squeezefcn", "0.0062 vs 0.0076"), ("frfcn", "0.0064 vs 0.0076")];
        for (n, p) in paper {
            out.extend(loss_vs_nvidia("1", f, n, format!("{} reaches a lower validation loss than Nvidia*", pretty(n)), p, true));
        }
        out.extend(epochs_claim("1", f, "F-RFCN reaches its minimum in fewer epochs than Nvidia*", "89 vs 96 epochs", None));
    }
    if let Some(sp) = sparse {
        for (n, p) in [("squeezefcn", "0.009 vs 0.009"), ("frfcn", "0.0077 vs 0.009")] {
            let text = format!("under sparse sampling {} reaches a lower validation loss than Nvidia*", pretty(n));
            out.extend(loss_vs_nvidia("2", sp, n, text, p, true));
        }
        let text = "under sparse sampling F-RFCN converges about an order of magnitude faster than Nvidia* (epochs to the minimum)";
        // An order of magnitude, taken as 5x or more.
        out.extend(epochs_claim("2", sp, text, "24 vs 233 epochs", Some(5.0)));
        let text = "under sparse sampling FCN does worse than Nvidia* (higher validation loss)".to_string();
        out.extend(loss_vs_nvidia("2", sp, "fcn", text, "0.013 vs 0.009", false));
    }
    if let Some(t3) = full.and_then(|f| f.closed_loop.as_ref()) {
        for pt in &t3.passes {
            let get = |n: &str, f: fn(&crate::sim::closed_loop::Totals) -> Option<f64>| -> Vec<(u64, f64)> {
                pt.nets.get(n).map_or(Vec::new(), |r| r.per_seed.iter().filter_map(|(s, t)| f(t).map(|v| (*s, v))).collect())
            };
            out.extend(claim(Spec {
                table: "3",
                claim: format!("F-RFCN drives with more autonomy than Nvidia* ({} pass)", pt.pass.name),
                paper: "85% vs 82%",
                a: ("F-RFCN", get("frfcn", |t| Some(t.autonomy * 100.0))),
                b: ("Nvidia*", get("nvidia", |t| Some(t.autonomy * 100.0))),
                lower: false,
                digits: 1,
                unit: "%",
            }));
            // A drive without failures has no distance per failure; it then counts its whole distance (a lower bound).
            let dist = |t: &crate::sim::closed_loop::Totals| Some(t.distance_to_failure_m.unwrap_or(t.distance_m));
            out.extend(claim(Spec {
                table: "3",
                claim: format!("F-RFCN drives farther per failure than Nvidia* ({} pass)", pt.pass.name),
                paper: "132.9 m vs 33.4 m",
                a: ("F-RFCN", get("frfcn", dist)),
                b: ("Nvidia*", get("nvidia", dist)),
                lower: false,
                digits: 1,
                unit: " m",
            }));
        }
    }
    out
}

pub fn render_markdown(claims: &[Claim]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "| table | the paper's claim | paper | here | t | verdict |");
    let _ = writeln!(s, "|---|---|---|---|---:|---|");
    for c in claims {
        let t = t_text(c);
        let v = if c.note.is_empty() { c.verdict.text().to_string() } else { format!("{} ({})", c.verdict.text(), c.note) };
        let _ = writeln!(s, "| {} | {} | {} | {} | {} | **{}** |", c.table, c.claim, c.paper, c.here, t, v);
    }
    let _ = writeln!(
        s,
        "\nVerdicts: the t of the difference in the claimed direction against the two-sided 5% critical value of Student's t. \
         The seed draws the run split, so both nets of a seed share their validation runs; where both ran the same seeds the \
         test is paired (the per-seed differences, seeds - 1 degrees of freedom: 4.303 for 3 seeds), so a split's difficulty \
         cancels; otherwise Welch's t at the seeds of both nets - 2. Beyond the critical value in the claimed direction: \
         reproduced; beyond it the other way: not reproduced; in between, or a single seed: not distinguishable."
    );
    s
}

fn t_text(c: &Claim) -> String {
    match (c.t, c.test) {
        (Some(t), Some(test)) => {
            let t = if t.is_finite() { format!("{t:.2}") } else { format!("{t}") };
            let kind = match test.kind {
                TestKind::Paired => "paired",
                TestKind::Welch => "welch",
            };
            format!("{t} ({kind}, {} df)", test.df)
        }
        _ => "-".to_string(),
    }
}

pub fn render_text(claims: &[Claim]) -> String {
    let mut s = String::from("\nThe paper's claims at these seeds:\n");
    for c in claims {
        let note = if c.note.is_empty() { String::new() } else { format!("; {}", c.note) };
        let _ = writeln!(s, "  [{}] Table {}: {}: {} (paper: {}; t {}){}", c.verdict.text(), c.table, c.claim, c.here, c.paper, t_text(c), note);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seeds(v: &[f64]) -> Vec<(u64, f64)> {
        v.iter().enumerate().map(|(i, &x)| (i as u64 + 1, x)).collect()
    }

    #[test]
    fn verdicts_follow_welch_t_against_the_critical_value() {
        // Different seeds, so Welch. Hand-computed: a = 1, 2, 3 (mean 2, sd 1),
        // b = 5, 6, 7 (mean 6, sd 1): se = sqrt(1/3 + 1/3) = 0.8165,
        // t = 4 / 0.8165 = 4.899 > 2.776 (4 df).
        #[allow(clippy::type_complexity)]
        let welch = |a: &[f64], b: &[f64]| -> (Vec<(u64, f64)>, Vec<(u64, f64)>) {
            (seeds(a), b.iter().enumerate().map(|(i, &x)| (i as u64 + 11, x)).collect())
        };
        let (a, b) = welch(&[1.0, 2.0, 3.0], &[5.0, 6.0, 7.0]);
        let (v, t, test) = compare(&a, &b, true);
        assert_eq!((v, test), (Verdict::Reproduced, Some(Test::welch(4))));
        assert!((t.unwrap() - 4.898979).abs() < 1e-5);
        // The same numbers the other way round contradict the claim.
        assert_eq!(compare(&b, &a, true).0, Verdict::NotReproduced);
        // "Higher than" flips the direction.
        assert_eq!(compare(&b, &a, false).0, Verdict::Reproduced);
        // Means 2 and 3 with sd 1: t = 1.22, inside the band.
        let (a, b) = welch(&[1.0, 2.0, 3.0], &[2.0, 3.0, 4.0]);
        assert_eq!(compare(&a, &b, true).0, Verdict::NotDistinguishable);
        // One seed cannot tell.
        assert_eq!(compare(&seeds(&[1.0]), &seeds(&[9.0]), true), (Verdict::NotDistinguishable, None, None));
    }

    #[test]
    fn the_same_seeds_are_compared_pairwise() {
        // Seeds 1-3: a = 1, 2, 3, b = 1.5, 2.6, 3.4. The differences b - a are
        // 0.5, 0.6, 0.4 (mean 0.5, sd 0.1): t = 0.5 / (0.1 / sqrt 3) = 8.660,
        // beyond 4.303 at 2 df. Unpaired, the seeds' spread (sd 1 and 0.95)
        // would hide it: Welch's t = 0.5 / 0.797 = 0.63.
        let a = seeds(&[1.0, 2.0, 3.0]);
        let b = seeds(&[1.5, 2.6, 3.4]);
        let (v, t, test) = compare(&a, &b, true);
        assert_eq!((v, test), (Verdict::Reproduced, Some(Test::paired(2))));
        assert!((t.unwrap() - 8.660254).abs() < 1e-5, "{t:?}");
        // The pairing follows the seed, not the order the runs were listed in.
        let shuffled = vec![b[2], b[0], b[1]];
        assert_eq!(compare(&a, &shuffled, true).1, t);
        // Paired the other way round: the claim is contradicted.
        assert_eq!(compare(&b, &a, true).0, Verdict::NotReproduced);
        // Only seeds 1 and 2 on one side: not the same seeds, so Welch.
        assert_eq!(compare(&a, &b[..2], true).2, Some(Test::welch(3)));
        // Differences of 0.5, -0.4, 0.6 (mean 0.233, sd 0.551): t = 0.73, inside the band.
        let c = seeds(&[1.5, 1.6, 3.6]);
        assert_eq!(compare(&a, &c, true).0, Verdict::NotDistinguishable);
    }

    #[test]
    fn a_claim_names_its_test_on_screen_and_in_json() {
        let spec = |a: &[f64], b: &[f64]| Spec {
            table: "1",
            claim: "a is lower than b".into(),
            paper: "1 vs 2",
            a: ("a", seeds(a)),
            b: ("b", seeds(b)),
            lower: true,
            digits: 1,
            unit: "",
        };
        // Per-seed differences 1.0, 1.1, 0.9: mean 1, sd 0.1, t = 1 / (0.1 / sqrt 3) = 17.32.
        let c = claim(spec(&[1.0, 2.0, 3.0], &[2.0, 3.1, 3.9])).expect("both nets have figures");
        let md = render_markdown(std::slice::from_ref(&c));
        assert!(md.contains("| 17.32 (paired, 2 df) | **reproduced** |"), "{md}");
        assert_eq!(serde_json::to_value(&c).unwrap()["test"], serde_json::json!({"kind": "paired", "df": 2}));
        // One seed: no t, no test.
        let one = claim(spec(&[1.0], &[2.0])).unwrap();
        assert!(serde_json::to_value(&one).unwrap()["test"].is_null());
        assert!(render_markdown(&[one]).contains("| - | **not distinguishable** |"));
    }
}
