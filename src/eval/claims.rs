//! The paper's claims, checked against the tables over seeds. Each claim
//! compares two nets' per-seed figures with Welch's t statistic against the
//! two-sided 5% critical value for the pooled degrees of freedom: the
//! claimed direction and significant is "reproduced", the opposite
//! direction and significant is "not reproduced", anything else (or a
//! single seed) is "not distinguishable". Three seeds is little; the
//! verdicts say so rather than read noise as a result.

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

/// Tests "a is lower than b" (`lower = true`) or "a is higher than b".
pub fn compare(a: &[f64], b: &[f64], lower: bool) -> (Verdict, Option<f64>) {
    if a.len() < 2 || b.len() < 2 {
        return (Verdict::NotDistinguishable, None);
    }
    let (ma, sa) = mean_sd(a);
    let (mb, sb) = mean_sd(b);
    let se = (sa * sa / a.len() as f64 + sb * sb / b.len() as f64).sqrt();
    let diff = if lower { mb - ma } else { ma - mb };
    let t = if se > 0.0 {
        diff / se
    } else if diff == 0.0 {
        0.0
    } else {
        diff.signum() * f64::INFINITY
    };
    let df = a.len() + b.len() - 2;
    let crit = T_CRIT.get(df - 1).copied().unwrap_or(2.0);
    let v = if t > crit {
        Verdict::Reproduced
    } else if t < -crit {
        Verdict::NotReproduced
    } else {
        Verdict::NotDistinguishable
    };
    (v, Some(t))
}

fn fmt(v: &[f64], digits: usize, unit: &str) -> String {
    if v.is_empty() {
        return "missing".into();
    }
    let (m, s) = mean_sd(v);
    if v.len() > 1 { format!("{m:.digits$}{unit} ± {s:.digits$}{unit}") } else { format!("{m:.digits$}{unit}") }
}

/// A net's per-seed figure from a report, where every seed has it.
fn per_seed(r: &Report, net: &str, f: fn(&super::compare::TrainingResult) -> Option<f64>) -> Vec<f64> {
    r.runs.iter().filter(|x| x.model == net).filter_map(f).collect()
}

struct Spec<'a> {
    table: &'a str,
    claim: String,
    paper: &'a str,
    a: (&'a str, Vec<f64>),
    b: (&'a str, Vec<f64>),
    lower: bool,
    digits: usize,
    unit: &'a str,
}

fn claim(s: Spec) -> Option<Claim> {
    if s.a.1.is_empty() || s.b.1.is_empty() {
        return None;
    }
    let (verdict, t) = compare(&s.a.1, &s.b.1, s.lower);
    Some(Claim {
        table: s.table.into(),
        claim: s.claim,
        paper: s.paper.into(),
        here: format!("{} {} vs {} {} ({} and {} seeds)", s.a.0, fmt(&s.a.1, s.digits, s.unit), s.b.0, fmt(&s.b.1, s.digits, s.unit), s.a.1.len(), s.b.1.len()),
        t,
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
    let min_loss = |r: &super::compare::TrainingResult| r.conv.min_loss;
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

/// The paper's claims that the reports can test.
pub fn check(full: Option<&Report>, sparse: Option<&Report>) -> Vec<Claim> {
    let mut out = Vec::new();
    let min_epoch = |r: &super::compare::TrainingResult| r.conv.min_epoch.map(|e| e as f64);
    if let Some(f) = full {
        let paper = [("fcn", "0.0061 vs 0.0076"), ("squeezefcn", "0.0062 vs 0.0076"), ("frfcn", "0.0064 vs 0.0076")];
        for (n, p) in paper {
            out.extend(loss_vs_nvidia("1", f, n, format!("{} reaches a lower validation loss than Nvidia*", pretty(n)), p, true));
        }
        out.extend(claim(Spec {
            table: "1",
            claim: "F-RFCN reaches its minimum in fewer epochs than Nvidia*".into(),
            paper: "89 vs 96 epochs",
            a: ("F-RFCN", per_seed(f, "frfcn", min_epoch)),
            b: ("Nvidia*", per_seed(f, "nvidia", min_epoch)),
            lower: true,
            digits: 1,
            unit: "",
        }));
    }
    if let Some(sp) = sparse {
        for (n, p) in [("squeezefcn", "0.009 vs 0.009"), ("frfcn", "0.0077 vs 0.009")] {
            let text = format!("under sparse sampling {} reaches a lower validation loss than Nvidia*", pretty(n));
            out.extend(loss_vs_nvidia("2", sp, n, text, p, true));
        }
        let a = per_seed(sp, "frfcn", min_epoch);
        let b = per_seed(sp, "nvidia", min_epoch);
        if let Some(mut c) = claim(Spec {
            table: "2",
            claim: "under sparse sampling F-RFCN converges about an order of magnitude faster than Nvidia* (epochs to the minimum)".into(),
            paper: "24 vs 233 epochs",
            a: ("F-RFCN", a.clone()),
            b: ("Nvidia*", b.clone()),
            lower: true,
            digits: 1,
            unit: "",
        }) {
            let ratio = mean_sd(&b).0 / mean_sd(&a).0.max(1e-9);
            c.note = format!("Nvidia* / F-RFCN epochs: {ratio:.1}x");
            if c.verdict == Verdict::Reproduced && ratio < 5.0 {
                c.verdict = Verdict::NotReproduced;
                c.note += "; faster, but not by an order of magnitude (taken as 5x or more)";
            }
            out.push(c);
        }
        let text = "under sparse sampling FCN does worse than Nvidia* (higher validation loss)".to_string();
        out.extend(loss_vs_nvidia("2", sp, "fcn", text, "0.013 vs 0.009", false));
    }
    if let Some(t3) = full.and_then(|f| f.closed_loop.as_ref()) {
        for pt in &t3.passes {
            let get = |n: &str, f: fn(&crate::sim::closed_loop::Totals) -> Option<f64>| -> Vec<f64> {
                pt.nets.get(n).map_or(Vec::new(), |r| r.per_seed.iter().filter_map(|(_, t)| f(t)).collect())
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
        let t = c.t.map_or("-".to_string(), |t| if t.is_finite() { format!("{t:.2}") } else { format!("{t}") });
        let v = if c.note.is_empty() { c.verdict.text().to_string() } else { format!("{} ({})", c.verdict.text(), c.note) };
        let _ = writeln!(s, "| {} | {} | {} | {} | {} | **{}** |", c.table, c.claim, c.paper, c.here, t, v);
    }
    let _ = writeln!(
        s,
        "\nVerdicts: Welch's t of the difference in the claimed direction against the two-sided 5% critical value of Student's t \
         (degrees of freedom: seeds of both nets - 2; 2.776 for 3 + 3 seeds). Beyond it in the claimed direction: reproduced; \
         beyond it the other way: not reproduced; in between, or a single seed: not distinguishable."
    );
    s
}

pub fn render_text(claims: &[Claim]) -> String {
    let mut s = String::from("\nThe paper's claims at these seeds:\n");
    for c in claims {
        let note = if c.note.is_empty() { String::new() } else { format!("; {}", c.note) };
        let _ = writeln!(s, "  [{}] Table {}: {}: {} (paper: {}){}", c.verdict.text(), c.table, c.claim, c.here, c.paper, note);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts_follow_welch_t_against_the_critical_value() {
        // Hand-computed: a = 1, 2, 3 (mean 2, sd 1), b = 5, 6, 7 (mean 6, sd 1):
        // se = sqrt(1/3 + 1/3) = 0.8165, t = 4 / 0.8165 = 4.899 > 2.776.
        let (v, t) = compare(&[1.0, 2.0, 3.0], &[5.0, 6.0, 7.0], true);
        assert_eq!(v, Verdict::Reproduced);
        assert!((t.unwrap() - 4.898979).abs() < 1e-5);
        // The same numbers the other way round contradict the claim.
        assert_eq!(compare(&[5.0, 6.0, 7.0], &[1.0, 2.0, 3.0], true).0, Verdict::NotReproduced);
        // "Higher than" flips the direction.
        assert_eq!(compare(&[5.0, 6.0, 7.0], &[1.0, 2.0, 3.0], false).0, Verdict::Reproduced);
        // Means 2 and 3 with sd 1: t = 1.22, inside the band.
        assert_eq!(compare(&[1.0, 2.0, 3.0], &[2.0, 3.0, 4.0], true).0, Verdict::NotDistinguishable);
        // One seed cannot tell.
        assert_eq!(compare(&[1.0], &[9.0], true), (Verdict::NotDistinguishable, None));
    }
}
