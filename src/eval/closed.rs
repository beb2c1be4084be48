//! Table 3 inside `drive eval`: every trained net of every seed drives the
//! closed-loop protocol of `drive sim` (day, then the same tracks with the
//! looks cycled over day, night and flashlight), and the figures are
//! reported per net as mean and spread over seeds, beside the expert who
//! recorded the data and the straight-ahead policy. Each drive is saved to
//! OUT/closed-loop/PASS/NAME.json, so an interrupted eval does not drive
//! it again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::result::TrainingResult;
use super::stats::{Cell, cell};
use crate::checkpoint;
use crate::device::DeviceKind;
use crate::fsutil::write_atomic;
use crate::sim::Condition;
use crate::sim::closed_loop::{self, ExpertPolicy, STRAIGHT_MOTOR, StraightPolicy, Totals, Trial, drive_all};
use crate::sim::pilot::drive_net;

/// `drive sim`'s default protocol: tracks per direction, both directions, seconds per trial, seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Protocol {
    pub trials: usize,
    pub seconds: f32,
    pub seed: u64,
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol { trials: 10, seconds: 60.0, seed: 1 }
    }
}

/// A pass over the trials under one cycle of looks.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Pass {
    pub name: String,
    pub conditions: Vec<Condition>,
}

pub fn passes() -> Vec<Pass> {
    vec![
        Pass { name: "day".into(), conditions: vec![Condition::Day] },
        Pass { name: "mixed".into(), conditions: vec![Condition::Day, Condition::Night, Condition::Flashlight] },
    ]
}

/// What is saved per drive; `key` says which checkpoint and protocol it was.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Saved {
    key: String,
    totals: Totals,
}

/// One net's figures over its seeds in one pass.
#[derive(Clone, Debug, Serialize)]
pub struct NetRow {
    pub autonomy: Cell,
    pub failures: Cell,
    pub time_to_failure_s: Cell,
    pub distance_to_failure_m: Cell,
    pub mean_speed_mps: Cell,
    pub per_seed: Vec<(u64, Totals)>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PassTable {
    pub pass: Pass,
    /// net -> its row, in the plan's net order (see `order`).
    pub nets: BTreeMap<String, NetRow>,
    pub order: Vec<String>,
    pub baselines: Vec<Totals>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Table3 {
    pub protocol: Protocol,
    pub passes: Vec<PassTable>,
}

fn trials(p: &Protocol, pass: &Pass) -> Vec<Trial> {
    closed_loop::trials(p.trials, &[false, true], &pass.conditions, p.seconds, p.seed)
}

/// Drives (or reads back) one policy's pass; `key` identifies what drove.
/// A drive saved under `legacy` (the key before drives were keyed by
/// content) is read back too, and saved again under `key`.
fn cached(path: &Path, key: &str, legacy: Option<&str>, drive: impl FnOnce() -> Result<Totals>) -> Result<Totals> {
    let save = |totals: &Totals| -> Result<()> {
        // write_atomic creates the pass folder.
        write_atomic(path, (serde_json::to_string_pretty(&Saved { key: key.to_string(), totals: totals.clone() })? + "\n").as_bytes())
    };
    if let Ok(text) = std::fs::read_to_string(path)
        && let Ok(s) = serde_json::from_str::<Saved>(&text)
    {
        if s.key == key {
            return Ok(s.totals);
        }
        if legacy.is_some_and(|l| s.key == l) {
            save(&s.totals)?;
            return Ok(s.totals);
        }
    }
    let totals = drive()?;
    save(&totals)?;
    Ok(totals)
}

/// What a checkpoint is, whatever path names it: its net and the SHA-256
/// of its weights file.
pub fn checkpoint_identity(model: &str, ck: &Path) -> Result<String> {
    use sha2::Digest;
    let file = ck.join("weights.bpk");
    let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
    let hash = sha2::Sha256::digest(&bytes);
    Ok(format!("{model} weights sha256 {}", hash.iter().map(|b| format!("{b:02x}")).collect::<String>()))
}

/// Where one run's drive of a pass is saved, and its keys: by content (a
/// resumed run's new best, or the same folder spelled another way, `--out t`
/// and `--out /abs/t`, is what it is), and the path-spelled key of drives
/// saved before.
fn net_drive(root: &Path, pass: &Pass, proto: &str, r: &TrainingResult) -> Result<(PathBuf, String, String)> {
    let ck = PathBuf::from(&r.dir).join("best");
    let key = format!("{proto} {}", checkpoint_identity(&r.model, &ck)?);
    let legacy = format!("{proto} {} best epoch {:?}", ck.display(), r.conv.min_epoch);
    Ok((root.join(&pass.name).join(format!("{}-seed{}.json", r.model, r.seed)), key, legacy))
}

/// The drives of `table` not saved yet (for `--report`, which drives
/// nothing), one line each.
pub fn missing_drives(out: &Path, runs: &[TrainingResult], p: &Protocol) -> Result<Vec<String>> {
    let root = out.join("closed-loop");
    let saved = |path: &Path, keys: &[&str]| {
        std::fs::read_to_string(path).ok().and_then(|t| serde_json::from_str::<Saved>(&t).ok()).is_some_and(|s| keys.contains(&s.key.as_str()))
    };
    let mut missing = Vec::new();
    for pass in passes() {
        let proto = serde_json::to_string(&(p, &pass)).expect("protocol serialises");
        for r in runs {
            let (path, key, legacy) = net_drive(&root, &pass, &proto, r)?;
            if !saved(&path, &[&key, &legacy]) {
                missing.push(format!("{}: not driven yet ({} pass, {} seed {})", path.display(), pass.name, r.model, r.seed));
            }
        }
        for base in ["expert", "straight"] {
            let path = root.join(&pass.name).join(format!("{base}.json"));
            if !saved(&path, &[&proto]) {
                missing.push(format!("{}: not driven yet ({} pass, the {base} baseline)", path.display(), pass.name));
            }
        }
    }
    Ok(missing)
}

/// Drives every run's best checkpoint and the two baselines through every
/// pass. None if interrupted.
pub fn table(
    out: &Path,
    runs: &[TrainingResult],
    order: &[String],
    p: &Protocol,
    device: DeviceKind,
    interrupt: &std::sync::atomic::AtomicBool,
    progress: bool,
) -> Result<Option<Table3>> {
    let root = out.join("closed-loop");
    let mut tables = Vec::new();
    for pass in passes() {
        let ts = trials(p, &pass);
        let proto = serde_json::to_string(&(p, &pass)).expect("protocol serialises");
        let mut nets: BTreeMap<String, NetRow> = BTreeMap::new();
        let mut per: BTreeMap<String, Vec<(u64, Totals)>> = BTreeMap::new();
        for r in runs {
            if interrupt.load(Ordering::SeqCst) {
                return Ok(None);
            }
            let (path, key, legacy) = net_drive(&root, &pass, &proto, r)?;
            let ck = PathBuf::from(&r.dir).join("best");
            let totals = cached(&path, &key, Some(&legacy), || {
                if progress {
                    eprintln!("drive eval: closed loop, {} pass: {} seed {} drives {} trials", pass.name, r.model, r.seed, ts.len());
                }
                let (net, _) = checkpoint::load(&ck, &device.device())?;
                let res = drive_net(&net, &r.model, &ts, device, None, progress)?;
                Ok(closed_loop::totals(&r.model, &res))
            })?;
            per.entry(r.model.clone()).or_default().push((r.seed, totals));
        }
        for (name, rows) in per {
            let col = |f: fn(&Totals) -> Option<f64>| cell(&rows.iter().map(|(_, t)| f(t)).collect::<Vec<_>>());
            nets.insert(
                name,
                NetRow {
                    autonomy: col(|t| Some(t.autonomy)),
                    failures: col(|t| Some(t.failures as f64)),
                    time_to_failure_s: col(|t| t.time_to_failure_s),
                    distance_to_failure_m: col(|t| t.distance_to_failure_m),
                    mean_speed_mps: col(|t| Some(t.mean_speed_mps)),
                    per_seed: rows,
                },
            );
        }
        let key = proto.clone();
        let expert = cached(&root.join(&pass.name).join("expert.json"), &key, None, || {
            Ok(closed_loop::totals("expert", &drive_all(&|t: &Trial| ExpertPolicy::new(t.seed, t), "expert", &ts, None, progress)?))
        })?;
        let straight = cached(&root.join(&pass.name).join("straight.json"), &key, None, || {
            Ok(closed_loop::totals("straight", &drive_all(&|_: &Trial| StraightPolicy { motor: STRAIGHT_MOTOR }, "straight", &ts, None, progress)?))
        })?;
        tables.push(PassTable { pass, nets, order: order.to_vec(), baselines: vec![expert, straight] });
    }
    Ok(Some(Table3 { protocol: p.clone(), passes: tables }))
}

/// Per-failure figures: "no failure" when no seed failed at all.
fn per_failure(c: &Cell, digits: usize, unit: &str) -> String {
    if c.n == 0 { "no failure".into() } else { super::stats::fmt_scaled(c, 1.0, digits, unit) }
}

fn pct(c: &Cell) -> String {
    super::stats::fmt_scaled(c, 100.0, 1, "%")
}

/// Table 3 as Markdown: one table per pass, nets then baselines.
pub fn render_markdown(t: &Table3) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let p = &t.protocol;
    let _ = writeln!(
        s,
        "Closed loop (`drive sim`'s protocol, docs/sim.md): {} tracks x both directions x {} s, seed {}, each net's best checkpoint; \
         autonomy = (t - 6 n) / t. With several seeds: mean ± sample standard deviation over seeds; \
         \"(k/n)\" after a per-failure figure: only k of n seeds failed at all. Read autonomy beside the mean speed: a net that crawls fails less.\n",
        p.trials, p.seconds, p.seed
    );
    for pt in &t.passes {
        let looks: Vec<&str> = pt.pass.conditions.iter().map(|c| c.name()).collect();
        let _ = writeln!(s, "**{} pass** (looks: {}):\n", pt.pass.name, looks.join(", "));
        let _ = writeln!(s, "| policy | autonomy | failures | time to failure | distance to failure | mean speed |");
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
        for name in &pt.order {
            let Some(r) = pt.nets.get(name) else { continue };
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {} |",
                pct(&r.autonomy),
                super::stats::fmt_scaled(&r.failures, 1.0, 1, ""),
                per_failure(&r.time_to_failure_s, 1, " s"),
                per_failure(&r.distance_to_failure_m, 1, " m"),
                super::stats::fmt_scaled(&r.mean_speed_mps, 1.0, 2, " m/s"),
            );
        }
        for b in &pt.baselines {
            let name = if b.policy == "straight" { format!("straight (motor {STRAIGHT_MOTOR})") } else { b.policy.clone() };
            let opt = |v: Option<f64>, u: &str| v.map_or("no failure".to_string(), |x| format!("{x:.1}{u}"));
            let _ = writeln!(
                s,
                "| {name} | {:.1}% | {} | {} | {} | {:.2} m/s |",
                b.autonomy * 100.0,
                b.failures,
                opt(b.time_to_failure_s, " s"),
                opt(b.distance_to_failure_m, " m"),
                b.mean_speed_mps
            );
        }
        s.push('\n');
    }
    let _ = writeln!(s, "The paper's Table 3 (real test track, F-RFCN vs Nvidia*): autonomy 85% vs 82%, 124 s vs 72.75 s and 132.9 m vs 33.4 m to failure.");
    s
}

/// Table 3 for the terminal: autonomy and distance per failure by pass.
pub fn render_text(t: &Table3) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "\nTable 3 (closed loop, {} tracks x 2 directions x {} s; autonomy, failures, distance per failure):", t.protocol.trials, t.protocol.seconds);
    for pt in &t.passes {
        let _ = writeln!(s, "  {} pass:", pt.pass.name);
        for name in &pt.order {
            let Some(r) = pt.nets.get(name) else { continue };
            let _ = writeln!(
                s,
                "    {name:<12} {:>16} {:>14} failures {:>22}",
                pct(&r.autonomy),
                super::stats::fmt_scaled(&r.failures, 1.0, 1, ""),
                per_failure(&r.distance_to_failure_m, 1, " m")
            );
        }
        for b in &pt.baselines {
            let d = b.distance_to_failure_m.map_or("no failure".to_string(), |x| format!("{x:.1} m"));
            let _ = writeln!(s, "    {:<12} {:>15.1}% {:>14} failures {:>22}", b.policy, b.autonomy * 100.0, b.failures, d);
        }
    }
    s
}
