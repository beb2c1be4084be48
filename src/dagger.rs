//! `drive dagger`: dataset aggregation (Ross, Gordon and Bagnell 2011) on
//! the built-in track. A net trained on the expert's drives has only seen
//! the states the expert visits; once it drifts it meets states it never
//! saw, and its errors compound. Each round the net drives new tracks, the
//! expert says at every tick what it would command in the state the car is
//! in, those frames and labels are recorded as runs in the synth layout,
//! and the net is fine-tuned on the original runs plus every round's.
//!
//! Each round is three steps, each left complete on disk before the next
//! starts, so an interrupted loop resumes at the step it was in:
//! `round-NN/runs/` (renamed into place whole), `round-NN/train/` (a
//! training that resumes exactly), `round-NN/eval.json` (the closed-loop
//! figures). `round-00/eval.json` scores the starting checkpoint.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint;
use crate::device::DeviceKind;
use crate::facts::splitmix;
use crate::fsutil::write_atomic;
use crate::sim::car::Car;
use crate::sim::closed_loop::{self, Frames, Policy, Totals, Trial};
use crate::sim::expert::{Command, Expert};
use crate::sim::pilot::{NetPilot, Pilots};
use crate::sim::track::Track;
use crate::sim::Condition;
use crate::train::config::{Experiment, TrainConfig};
use crate::train::trainer;

/// Which commands move the car while a round records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Driver {
    /// The net drives; the expert only labels (DAgger with beta = 0 after
    /// the first round, which Ross et al. found best in practice: the data
    /// then holds exactly the states the net gets itself into).
    Net,
    /// The expert drives and labels: more expert data (behavioural
    /// cloning), the baseline DAgger improves on.
    Expert,
    /// At each 10 Hz decision the expert takes over with probability
    /// beta^round (DAgger's mixture policy, decaying towards the net).
    Mix,
}

/// The policy a round records: a driver, and the expert as the teacher
/// whose command in each state is the label.
struct Labelled {
    net: NetPilot,
    teacher: Expert,
    driver: Driver,
    beta: f64,
    rng: ChaCha8Rng,
    /// Whether the expert is steering right now (`Mix`), decided at each net decision.
    expert_drives: bool,
    label: Option<(f32, f32)>,
}

impl Policy for Labelled {
    fn name(&self) -> String {
        "dagger".into()
    }
    fn looks(&self, k: u64) -> bool {
        self.net.looks(k)
    }
    fn act(&mut self, k: u64, car: &Car, track: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        // The label is the expert's intent in this state; when the expert drives, it drives
        // as it does when it records (with its drift episodes and wobble).
        let Command { steering, motor, intent_steering, intent_motor, .. } = self.teacher.command(car, track);
        self.label = Some((intent_steering, intent_motor));
        let net = self.net.act(k, car, track, frames)?;
        Ok(match self.driver {
            Driver::Net => net,
            Driver::Expert => Some((steering, motor)),
            Driver::Mix => {
                if self.looks(k) {
                    self.expert_drives = self.rng.random_bool(self.beta.clamp(0.0, 1.0));
                }
                if self.expert_drives { Some((steering, motor)) } else { net }
            }
        })
    }
    fn reset(&mut self) {
        self.net.reset();
        self.teacher.progress = None;
        self.expert_drives = false;
    }
    fn label(&self) -> Option<(f32, f32)> {
        self.label
    }
    fn labels(&self) -> bool {
        true
    }
}

pub struct Options {
    pub checkpoint: PathBuf,
    pub rounds: usize,
    pub out: PathBuf,
    /// Tracks a round records (directions alternate).
    pub tracks: usize,
    pub seconds: f32,
    pub driver: Driver,
    pub beta: f64,
    /// The fine-tune of every round (epochs, rate, schedule, samples per epoch).
    pub fine_tune: TrainConfig,
    pub samples_per_epoch: Option<usize>,
    /// The closed-loop protocol every round is scored on (`drive sim`'s default).
    pub sim_trials: usize,
    pub sim_seconds: f32,
    pub device: DeviceKind,
    pub progress: bool,
    pub interrupt: Arc<AtomicBool>,
}

/// What a loop was started with; a rerun must match it (rounds may grow).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Setup {
    checkpoint: PathBuf,
    tracks: usize,
    seconds: f32,
    driver: Driver,
    beta: f64,
    fine_tune: TrainConfig,
    samples_per_epoch: Option<usize>,
    sim_trials: usize,
    sim_seconds: f32,
}

/// One pass of the closed-loop protocol.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Scored {
    pub day: Totals,
    pub night: Totals,
    pub wall_s: f64,
}

/// One round's figures (round 0: the starting checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Round {
    pub round: usize,
    pub checkpoint: String,
    /// Recordings the round added, and their windows (without mirror twins).
    pub runs: usize,
    pub windows_added: usize,
    /// The net's own autonomy on the round's recording tracks (the training conditions).
    pub collect_autonomy: Option<f64>,
    pub collect_s: f64,
    pub train_s: f64,
    pub samples_trained: usize,
    pub val_loss: Option<f64>,
    pub scored: Scored,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    pub rounds: Vec<Round>,
    pub driver: Driver,
    pub protocol: String,
    pub interrupted: bool,
}

fn round_dir(out: &Path, r: usize) -> PathBuf {
    out.join(format!("round-{r:02}"))
}

/// The checkpoint round `r` ends with (round 0: the starting one).
fn checkpoint_of(o: &Options, r: usize) -> PathBuf {
    if r == 0 { o.checkpoint.clone() } else { round_dir(&o.out, r).join("train").join("best") }
}

/// Round `r`'s recording tracks: seeds of their own, so that no round
/// drives a track of the scoring protocol or of another round.
fn collect_trials(o: &Options, r: usize, conditions: &[Condition]) -> Vec<Trial> {
    let per = o.tracks.div_ceil(2);
    let seed = splitmix(0x4441_6767 ^ (r as u64) << 8);
    let mut t = closed_loop::trials(per, &[false, true], conditions, o.seconds, seed);
    t.truncate(o.tracks);
    t
}

/// The conditions the checkpoint's training data was recorded in (the
/// built-in sets' cycle), so that the rounds add states of the same world.
fn training_conditions(e: &Experiment) -> Vec<Condition> {
    match e.data_path {
        None => crate::sim::cache::builtin_options(e.data.builtin).1.conditions,
        Some(_) => vec![Condition::Day],
    }
}

/// `drive sim`'s default protocol (10 tracks x both directions x 60 s),
/// by day and at night.
fn score(o: &Options, ck: &Path) -> Result<Scored> {
    let started = Instant::now();
    let (net, meta) = checkpoint::load(ck, &o.device.device())?;
    let name = meta.model.kind.name();
    let pass = |c: Condition| -> Result<Totals> {
        let trials = closed_loop::trials(o.sim_trials, &[false, true], &[c], o.sim_seconds, 1);
        let res = crate::sim::pilot::drive_net(&net, name, &trials, o.device, None, o.progress)?;
        Ok(closed_loop::totals(name, &res))
    };
    Ok(Scored { day: pass(Condition::Day)?, night: pass(Condition::Night)?, wall_s: started.elapsed().as_secs_f64() })
}

/// Records round `r`'s runs with the net of round `r - 1` driving, into
/// `round-NN/runs/` whole (a temporary folder renamed into place).
fn collect(o: &Options, r: usize, conditions: &[Condition]) -> Result<(PathBuf, Option<f64>, f64)> {
    let dir = round_dir(&o.out, r);
    let runs = dir.join("runs");
    let stats = dir.join("collect.json");
    if runs.is_dir() && stats.is_file() {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats)?).with_context(|| format!("parsing {}", stats.display()))?;
        return Ok((runs, v["autonomy"].as_f64(), v["wall_s"].as_f64().unwrap_or(0.0)));
    }
    let started = Instant::now();
    let ck = checkpoint_of(o, r - 1);
    let (net, meta) = checkpoint::load(&ck, &o.device.device())?;
    let trials = collect_trials(o, r, conditions);
    let tmp = dir.join(format!(".runs.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let pilots = Pilots::new(&net, o.device)?;
    let beta = match o.driver {
        Driver::Mix => o.beta.powi(r as i32),
        Driver::Net => 0.0,
        Driver::Expert => 1.0,
    };
    let make = |t: &Trial| {
        Labelled {
            net: pilots.make(meta.model.kind.name()),
            teacher: Expert::new(t.seed, &t.look()),
            driver: o.driver,
            beta,
            rng: ChaCha8Rng::seed_from_u64(splitmix(t.seed ^ 0x006d_6978)),
            expert_drives: false,
            label: None,
        }
    };
    if o.progress {
        eprintln!("drive: dagger round {r}: {} drives {} new tracks x {} s ({:?} driving, the expert labelling)", ck.display(), trials.len(), o.seconds, o.driver);
    }
    let res = closed_loop::drive_all(&make, "dagger", &trials, Some(&tmp.join(format!("dagger-r{r:02}.mcap"))), o.progress)?;
    let autonomy = (o.driver != Driver::Expert).then(|| closed_loop::totals("dagger", &res).autonomy);
    let wall_s = started.elapsed().as_secs_f64();
    write_atomic(&tmp.join("README.txt"), format!("drive dagger round {r}: frames from {} driving ({:?}), commands the expert's labels\n", ck.display(), o.driver).as_bytes())?;
    if runs.exists() {
        std::fs::remove_dir_all(&runs).with_context(|| format!("removing the incomplete {}", runs.display()))?;
    }
    std::fs::rename(&tmp, &runs).with_context(|| format!("renaming {} to {}", tmp.display(), runs.display()))?;
    write_atomic(&stats, serde_json::to_string_pretty(&serde_json::json!({ "autonomy": autonomy, "wall_s": wall_s, "trials": res }))?.as_bytes())?;
    Ok((runs, autonomy, wall_s))
}

/// Fine-tunes round `r - 1`'s net on the original runs plus rounds 1..=r.
/// None: interrupted (its `last/` resumes on the next run).
fn fine_tune(o: &Options, r: usize, base: &Experiment) -> Result<Option<trainer::Summary>> {
    let out = round_dir(&o.out, r).join("train");
    let summary = out.join("summary.json");
    if let Ok(text) = std::fs::read_to_string(&summary) {
        let s: trainer::Summary = serde_json::from_str(&text).with_context(|| format!("parsing {}", summary.display()))?;
        if !s.interrupted {
            return Ok(Some(s));
        }
    }
    let mut exp = base.clone();
    exp.train = TrainConfig { seed: base.train.seed, topics: base.train.topics.clone(), fcn_activation: base.train.fcn_activation, ..o.fine_tune.clone() };
    if o.samples_per_epoch.is_some() {
        exp.data.samples_per_epoch = o.samples_per_epoch;
    }
    exp.extra_train_data = (1..=r).map(|k| round_dir(&o.out, k).join("runs")).collect();
    exp.init_from = Some(checkpoint_of(o, r - 1));
    let resume = out.join("last").join(checkpoint::TRAINING_STATE).is_file();
    let opts = trainer::Options {
        exp,
        out: out.clone(),
        device: o.device,
        resume,
        resume_epochs: None,
        resume_patience: None,
        force: false,
        progress: o.progress,
        interrupt: o.interrupt.clone(),
        stop_after_batches: None,
    };
    let s = trainer::train(&opts)?;
    Ok((!s.interrupted).then_some(s))
}

fn windows_in(runs: &Path, base: &Experiment) -> Result<(usize, usize)> {
    let files = crate::runs::dataset::find_runs(runs)?;
    let map = match &base.train.topics {
        Some(p) => crate::topics::TopicMap::load(p)?,
        None => crate::topics::TopicMap::default(),
    };
    // A round whose drives hold no usable window (a net that never set off) adds none.
    let windows = crate::runs::dataset::Dataset::open(&files, &map, &base.data).map_or(0, |ds| ds.runs.iter().map(|r| r.index.windows.len()).sum());
    Ok((files.len(), windows))
}

/// Refuses to continue a loop set up with other flags in the same folder; records the setup of a new one.
fn check_setup(o: &Options) -> Result<()> {
    let setup = Setup {
        checkpoint: o.checkpoint.clone(),
        tracks: o.tracks,
        seconds: o.seconds,
        driver: o.driver,
        beta: o.beta,
        fine_tune: o.fine_tune.clone(),
        samples_per_epoch: o.samples_per_epoch,
        sim_trials: o.sim_trials,
        sim_seconds: o.sim_seconds,
    };
    let setup_path = o.out.join("setup.json");
    match std::fs::read_to_string(&setup_path) {
        Ok(text) => {
            let saved: Setup = serde_json::from_str(&text).with_context(|| format!("parsing {}", setup_path.display()))?;
            if saved != setup {
                bail!(
                    "{} holds a dagger loop set up differently ({}); give another --out, or the same flags to continue it",
                    o.out.display(),
                    setup_path.display()
                );
            }
        }
        Err(_) => write_atomic(&setup_path, serde_json::to_string_pretty(&setup)?.as_bytes())?,
    }
    Ok(())
}

/// One round: collect and fine-tune (round 0 only scores the checkpoint), then score; `None` when interrupted.
fn run_round(o: &Options, r: usize, base: &Experiment, conditions: &[Condition]) -> Result<Option<Round>> {
    let dir = round_dir(&o.out, r);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let (mut runs, mut windows, mut collect_autonomy, mut collect_s, mut train_s, mut samples, mut val_loss) = (0, 0, None, 0.0, 0.0, 0, None);
    if r > 0 {
        let (runs_dir, a, s) = collect(o, r, conditions)?;
        (runs, windows) = windows_in(&runs_dir, base)?;
        (collect_autonomy, collect_s) = (a, s);
        let Some(t) = fine_tune(o, r, base)? else {
            return Ok(None);
        };
        train_s = t.wall_s;
        val_loss = t.min_loss;
        samples = std::fs::read_to_string(round_dir(&o.out, r).join("train").join("metrics.jsonl"))
            .map(|t| t.lines().filter_map(|l| serde_json::from_str::<trainer::EpochRow>(l).ok()).map(|e| e.samples).sum())
            .unwrap_or(0);
    }
    let ck = checkpoint_of(o, r);
    if o.progress {
        eprintln!("drive: dagger round {r}: scoring {} on the closed-loop protocol, day and night", ck.display());
    }
    let scored = score(o, &ck)?;
    let round = Round {
        round: r,
        checkpoint: ck.display().to_string(),
        runs,
        windows_added: windows,
        collect_autonomy,
        collect_s,
        train_s,
        samples_trained: samples,
        val_loss,
        scored,
    };
    if o.progress {
        eprintln!(
            "drive: dagger round {r}: autonomy day {:.1}% ({} failures), night {:.1}% ({} failures); {} windows added",
            round.scored.day.autonomy * 100.0,
            round.scored.day.failures,
            round.scored.night.autonomy * 100.0,
            round.scored.night.failures,
            round.windows_added
        );
    }
    Ok(Some(round))
}

/// The rounds, resuming wherever an earlier run of the same loop stopped.
pub fn run(o: &Options) -> Result<Summary> {
    if o.rounds == 0 || o.tracks == 0 {
        bail!("--rounds and --tracks must be at least 1");
    }
    let Some(base) = checkpoint::experiment(&o.checkpoint)? else {
        bail!(
            "{} carries no training state ({}): dagger fine-tunes on the checkpoint's own training data, so it needs \
             a trainer's checkpoint (OUT/best, OUT/last, or a shipped models/NET)",
            o.checkpoint.display(),
            checkpoint::TRAINING_STATE
        );
    };
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    check_setup(o)?;
    let conditions = training_conditions(&base);
    let mut rounds = Vec::new();
    let mut interrupted = false;
    for r in 0..=o.rounds {
        if o.interrupt.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        let dir = round_dir(&o.out, r);
        let done = dir.join("round.json");
        if let Ok(text) = std::fs::read_to_string(&done) {
            rounds.push(serde_json::from_str::<Round>(&text).with_context(|| format!("parsing {}", done.display()))?);
            continue;
        }
        let Some(round) = run_round(o, r, &base, &conditions)? else {
            interrupted = true;
            break;
        };
        write_atomic(&done, serde_json::to_string_pretty(&round)?.as_bytes())?;
        rounds.push(round);
    }
    let summary = Summary {
        rounds,
        driver: o.driver,
        protocol: format!(
            "{} tracks x both directions x {} s, day and night{}",
            o.sim_trials,
            o.sim_seconds,
            if (o.sim_trials, o.sim_seconds) == (10, 60.0) { " (drive sim's default protocol)" } else { "" }
        ),
        interrupted,
    };
    write_atomic(&o.out.join("dagger.json"), (serde_json::to_string_pretty(&summary)? + "\n").as_bytes())?;
    plot(&o.out.join("autonomy.png"), &summary)?;
    Ok(summary)
}

/// Autonomy against rounds, day and night.
fn plot(png: &Path, s: &Summary) -> Result<()> {
    use crate::plot::Curve;
    let pts = |f: fn(&Round) -> f64| s.rounds.iter().map(|r| (r.round as f64, f(r) * 100.0)).collect::<Vec<_>>();
    let curves = [
        Curve { name: "day", points: pts(|r| r.scored.day.autonomy), dashed: false },
        Curve { name: "night", points: pts(|r| r.scored.night.autonomy), dashed: false },
    ];
    let lo = curves.iter().flat_map(|c| c.points.iter().map(|p| p.1)).fold(100.0, f64::min);
    crate::plot::line_plot(png, "closed-loop autonomy by DAgger round", ("round (0: the starting net)", "autonomy (%)"), ((lo - 5.0).floor().min(90.0), 100.5), &curves)
}
