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
    /// The size of the difference beside the test; none with a single seed.
    pub effect: Option<Effect>,
    /// How the figure prints.
    #[serde(skip)]
    digits: usize,
    #[serde(skip)]
    unit: String,
}

/// A claim's difference, in the claimed direction (positive: as claimed),
/// in the figure's own unit.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Effect {
    /// Mean difference (paired: of the per-seed differences).
    pub diff: f64,
    /// Its 95% confidence interval, from the same t distribution as the test.
    pub ci95: [f64; 2],
    /// Cohen's d: paired, the mean difference over the differences' sd
    /// (d_z); Welch, over the pooled sd.
    pub cohen_d: f64,
    /// Paired only: the exact two-sided sign test.
    pub sign: Option<SignTest>,
}

/// Seeds whose difference goes the claimed way, of those that differ at
/// all, and the exact two-sided binomial p of as lopsided a split.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SignTest {
    pub as_claimed: usize,
    pub of: usize,
    pub p: f64,
}

/// The exact two-sided sign test of `k` of `n` (p = 1 for n = 0).
pub fn sign_test(k: usize, n: usize) -> SignTest {
    let low = k.min(n - k.min(n));
    let choose = |n: usize, r: usize| (0..r).fold(1f64, |c, i| c * (n - i) as f64 / (i + 1) as f64);
    let tail: f64 = (0..=low).map(|i| choose(n, i)).sum::<f64>() / 2f64.powi(n as i32);
    SignTest { as_claimed: k, of: n, p: (2.0 * tail).min(1.0) }
}

/// The effect of "a is lower than b" (`lower`) or higher, paired when both
/// ran the same seeds, as [`compare`] tests it.
pub fn effect(a: &[(u64, f64)], b: &[(u64, f64)], lower: bool) -> Option<Effect> {
    let (_, _, test) = compare(a, b, lower);
    let test = test?;
    let sign = if lower { 1.0 } else { -1.0 };
    let crit = T_CRIT.get(test.df - 1).copied().unwrap_or(2.0);
    Some(match test.kind {
        TestKind::Paired => {
            let d: Vec<f64> = a.iter().map(|(s, va)| sign * (b.iter().find(|x| x.0 == *s).expect("same seeds").1 - va)).collect();
            let (md, sd) = mean_sd(&d);
            let half = crit * sd / (d.len() as f64).sqrt();
            let differ = d.iter().filter(|x| **x != 0.0).count();
            Effect { diff: md, ci95: [md - half, md + half], cohen_d: md / sd, sign: Some(sign_test(d.iter().filter(|x| **x > 0.0).count(), differ)) }
        }
        TestKind::Welch => {
            let (va, vb): (Vec<f64>, Vec<f64>) = (a.iter().map(|x| x.1).collect(), b.iter().map(|x| x.1).collect());
            let ((ma, sa), (mb, sb)) = (mean_sd(&va), mean_sd(&vb));
            let md = sign * (mb - ma);
            let half = crit * (sa * sa / va.len() as f64 + sb * sb / vb.len() as f64).sqrt();
            let pooled = (((va.len() - 1) as f64 * sa * sa + (vb.len() - 1) as f64 * sb * sb) / (va.len() + vb.len() - 2) as f64).sqrt();
            Effect { diff: md, ci95: [md - half, md + half], cohen_d: md / pooled, sign: None }
        }
    })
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
fn per_seed(r: &Report, net: &str, f: fn(&super::result::TrainingResult) -> Option<f64>, keep: Keep) -> Vec<(u64, f64)> {
    r.runs.iter().filter(|x| x.model == net && keep(x.seed)).filter_map(|x| f(x).map(|v| (x.seed, v))).collect()
}

/// Which seeds a check takes (all, or the first three for the verdicts as they stood then).
pub type Keep<'a> = &'a dyn Fn(u64) -> bool;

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
    let effect = effect(&s.a.1, &s.b.1, s.lower);
    Some(Claim {
        table: s.table.into(),
        claim: s.claim,
        paper: s.paper.into(),
        here: format!("{} {} vs {} {} ({} and {} seeds)", s.a.0, fmt(&s.a.1, s.digits, s.unit), s.b.0, fmt(&s.b.1, s.digits, s.unit), s.a.1.len(), s.b.1.len()),
        t,
        test,
        verdict,
        note: String::new(),
        effect,
        digits: s.digits,
        unit: s.unit.to_string(),
    })
}

const NAMES: [(&str, &str); 4] = [("fcn", "FCN"), ("squeezefcn", "SqueezeFCN"), ("frfcn", "F-RFCN"), ("nvidia", "Nvidia*")];

fn pretty(n: &str) -> &str {
    NAMES.iter().find(|(k, _)| *k == n).map_or(n, |(_, p)| p)
}

/// `net`'s minimum validation loss against Nvidia*'s, seed by seed; `lower`:
/// the paper says `net`'s is the lower one.
fn loss_vs_nvidia(table: &'static str, r: &Report, net: &str, claim_text: String, paper: &'static str, lower: bool, keep: Keep) -> Option<Claim> {
    let min_loss = |r: &super::result::TrainingResult| r.conv.min_loss;
    claim(Spec {
        table,
        claim: claim_text,
        paper,
        a: (pretty(net), per_seed(r, net, min_loss, keep)),
        b: ("Nvidia*", per_seed(r, "nvidia", min_loss, keep)),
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
fn epochs_claim(table: &'static str, r: &Report, claim_text: &str, paper: &'static str, min_ratio: Option<f64>, keep: Keep) -> Option<Claim> {
    let min_epoch = |net: &str| -> (Vec<(u64, f64)>, Vec<u64>) {
        let runs: Vec<_> = r.runs.iter().filter(|x| x.model == net && keep(x.seed)).collect();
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
            effect: None,
            digits: 1,
            unit: String::new(),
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
    check_seeds(full, sparse, &|_| true)
}

/// The same on the seeds `keep` takes.
pub fn check_seeds(full: Option<&Report>, sparse: Option<&Report>, keep: Keep) -> Vec<Claim> {
    let mut out = Vec::new();
    if let Some(f) = full {
        let paper = [("fcn", "0.0061 vs 0.0076"), ("squeezefcn", "0.0062 vs 0.0076"), ("frfcn", "0.0064 vs 0.0076")];
        for (n, p) in paper {
            out.extend(loss_vs_nvidia("1", f, n, format!("{} reaches a lower validation loss than Nvidia*", pretty(n)), p, true, keep));
        }
        out.extend(epochs_claim("1", f, "F-RFCN reaches its minimum in fewer epochs than Nvidia*", "89 vs 96 epochs", None, keep));
    }
    if let Some(sp) = sparse {
        for (n, p) in [("squeezefcn", "0.009 vs 0.009"), ("frfcn", "0.0077 vs 0.009")] {
            let text = format!("under sparse sampling {} reaches a lower validation loss than Nvidia*", pretty(n));
            out.extend(loss_vs_nvidia("2", sp, n, text, p, true, keep));
        }
        let text = "under sparse sampling F-RFCN converges about an order of magnitude faster than Nvidia* (epochs to the minimum)";
        // An order of magnitude, taken as 5x or more.
        out.extend(epochs_claim("2", sp, text, "24 vs 233 epochs", Some(5.0), keep));
        let text = "under sparse sampling FCN does worse than Nvidia* (higher validation loss)".to_string();
        out.extend(loss_vs_nvidia("2", sp, "fcn", text, "0.013 vs 0.009", false, keep));
    }
    if let Some(t3) = full.and_then(|f| f.closed_loop.as_ref()) {
        for pt in &t3.passes {
            let get = |n: &str, f: fn(&crate::sim::closed_loop::Totals) -> Option<f64>| -> Vec<(u64, f64)> {
                pt.nets.get(n).map_or(Vec::new(), |r| r.per_seed.iter().filter(|(s, _)| keep(*s)).filter_map(|(s, t)| f(t).map(|v| (*s, v))).collect())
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

/// The verdict rule, once for every claim.
pub const RULE: &str = "Every claim is judged by one rule: the t statistic of the difference in the claimed direction \
    against the two-sided 5% critical value of Student's t (4.303 at 2 degrees of freedom, 2.776 at 4). The seed draws the \
    run split, so both nets of a seed share their validation runs; where both ran the same seeds the test is paired (the \
    per-seed differences, seeds - 1 degrees of freedom), so a split's difficulty cancels; otherwise Welch's t at the seeds \
    of both nets - 2. Beyond the critical value in the claimed direction: reproduced; beyond it the other way: not \
    reproduced; in between, or a single seed: not distinguishable. Beside it, not deciding: the mean difference in the \
    claimed direction (positive = as claimed) with its 95% confidence interval, Cohen's d (paired: d_z, the mean \
    difference over the differences' sd), and the exact two-sided sign test (seeds going the claimed way of those that \
    differ, and its p; at 5 seeds the smallest p it can give is 0.0625).";

/// A difference in the claim's unit: as many decimals as the figure.
fn num(c: &Claim, v: f64) -> String {
    format!("{v:.*}{}", c.digits, c.unit)
}

fn effect_cells(c: &Claim) -> [String; 3] {
    match &c.effect {
        Some(e) => [
            format!("{} [{}, {}]", num(c, e.diff), num(c, e.ci95[0]), num(c, e.ci95[1])),
            if e.cohen_d.is_finite() { format!("{:.2}", e.cohen_d) } else { format!("{}", e.cohen_d) },
            e.sign.as_ref().map_or("-".into(), |s| format!("{}/{}, p {:.3}", s.as_claimed, s.of, s.p)),
        ],
        None => ["-".into(), "-".into(), "-".into()],
    }
}

pub fn render_markdown(claims: &[Claim]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{RULE}\n");
    let _ = writeln!(s, "| table | the paper's claim | paper | here | difference [95% CI] | d | t | sign test | verdict |");
    let _ = writeln!(s, "|---|---|---|---|---|---:|---:|---|---|");
    for c in claims {
        let t = t_text(c);
        let [diff, d, sign] = effect_cells(c);
        let v = if c.note.is_empty() { c.verdict.text().to_string() } else { format!("{} ({})", c.verdict.text(), c.note) };
        let _ = writeln!(s, "| {} | {} | {} | {} | {diff} | {d} | {} | {sign} | **{}** |", c.table, c.claim, c.paper, c.here, t, v);
    }
    s
}

/// The claims whose verdict differs between `before` (fewer seeds) and `now`.
pub fn render_changes(before: &[Claim], now: &[Claim], before_label: &str) -> String {
    let mut s = String::new();
    for c in now {
        if let Some(b) = before.iter().find(|b| b.table == c.table && b.claim == c.claim) {
            if b.verdict != c.verdict {
                let _ = writeln!(s, "- Table {}: {}: {} at {before_label}, **{}** now", c.table, c.claim, b.verdict.text(), c.verdict.text());
            }
        }
    }
    if s.is_empty() {
        s = format!("- no verdict changed from {before_label}\n");
    }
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
    fn what_changed_names_the_claims_whose_verdict_moved() {
        let spec = |claim: &str, b: &[f64]| {
            claim_of(Spec { table: "1", claim: claim.into(), paper: "", a: ("a", seeds(&[1.0, 2.0, 3.0])), b: ("b", seeds(b)), lower: true, digits: 1, unit: "" })
        };
        let before = [spec("x", &[1.5, 2.6, 3.4]), spec("y", &[1.5, 1.6, 3.6])];
        let now = [spec("x", &[1.5, 2.6, 3.4]), spec("y", &[1.5, 2.6, 3.4])];
        let text = render_changes(&before, &now, "seeds 1-3");
        assert_eq!(text, "- Table 1: y: not distinguishable at seeds 1-3, **reproduced** now\n");
        assert_eq!(render_changes(&now, &now, "seeds 1-3"), "- no verdict changed from seeds 1-3\n");
    }

    fn claim_of(s: Spec) -> Claim {
        claim(s).expect("both sides have figures")
    }

    #[test]
    fn the_sign_test_is_the_exact_binomial() {
        // 5 of 5: 2 / 32; 4 of 5: 2 * 6 / 32; 3 of 5 and 0 of 0: 1.
        assert!((sign_test(5, 5).p - 0.0625).abs() < 1e-12);
        assert!((sign_test(4, 5).p - 0.375).abs() < 1e-12);
        assert!((sign_test(1, 5).p - 0.375).abs() < 1e-12);
        assert_eq!(sign_test(3, 5).p, 1.0);
        assert_eq!(sign_test(0, 0).p, 1.0);
        // 9 of 10: 2 * 11 / 1024.
        assert!((sign_test(9, 10).p - 22.0 / 1024.0).abs() < 1e-12);
    }

    #[test]
    fn welch_effects_use_the_pooled_sd() {
        // a = 1, 2, 3; b = 5, 6, 7 on other seeds: diff 4, pooled sd 1, d = 4; no sign test.
        let a = seeds(&[1.0, 2.0, 3.0]);
        let b: Vec<(u64, f64)> = [5.0, 6.0, 7.0].iter().enumerate().map(|(i, &x)| (i as u64 + 11, x)).collect();
        let e = effect(&a, &b, true).unwrap();
        assert_eq!((e.diff, e.cohen_d, e.sign.clone()), (4.0, 4.0, None));
        // 4 +- 2.776 * 0.8165.
        assert!((e.ci95[0] - (4.0 - 2.776 * (2.0f64 / 3.0).sqrt())).abs() < 1e-9, "{e:?}");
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
        assert!(md.contains("| 17.32 (paired, 2 df) | 3/3, p 0.250 | **reproduced** |"), "{md}");
        // Mean 1.0, sd 0.1, 2 df: 1 +- 4.303 * 0.1 / sqrt 3 = [0.75, 1.25]; d_z = 10.
        assert!(md.contains("| 1.0 [0.8, 1.2] | 10.00 |"), "{md}");
        let e = c.effect.as_ref().unwrap();
        assert!((e.ci95[0] - 0.75156).abs() < 1e-4 && (e.ci95[1] - 1.24844).abs() < 1e-4, "{e:?}");
        assert_eq!(serde_json::to_value(&c).unwrap()["test"], serde_json::json!({"kind": "paired", "df": 2}));
        // One seed: no t, no test.
        let one = claim(spec(&[1.0], &[2.0])).unwrap();
        assert!(serde_json::to_value(&one).unwrap()["test"].is_null());
        assert!(render_markdown(&[one]).contains("| - | - | - | - | **not distinguishable** |"));
    }
}
