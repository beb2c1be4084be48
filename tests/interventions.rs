//! Interventions in recordings: `drive synth --interventions` records a
//! weak autopilot with the expert taking over; the index reads the
//! takeovers back from the Bool topic as the simulation made them; inspect
//! reports them; training weights the windows around them.

use std::path::{Path, PathBuf};
use std::process::Command;

use drive::runs::config::DataConfig;
use drive::runs::dataset::{Dataset, Sample};
use drive::runs::index::RunIndex;
use drive::sim::synth::{SynthOptions, simulate_interventions};
use drive::sim::{self, Condition};
use drive::topics::{INTERVENTIONS_TOML, TopicMap};

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn map() -> TopicMap {
    TopicMap::parse(INTERVENTIONS_TOML, "configs/topics-interventions.toml").unwrap()
}

fn opts() -> SynthOptions {
    SynthOptions { runs: 2, seconds: 20.0, seed: 3, conditions: vec![Condition::Day, Condition::Night], topics: map(), interventions: true, ..SynthOptions::default() }
}

fn record(dir: &Path) -> Vec<PathBuf> {
    sim::synth(&opts(), dir, false).unwrap()
}

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("configs")
}

#[test]
fn the_recorded_takeovers_are_the_simulated_ones() {
    let dir = tempfile::tempdir().unwrap();
    let files = record(dir.path());
    for (i, f) in files.iter().enumerate() {
        let spec = opts().run(i);
        let ticks = simulate_interventions(&spec, &spec.scene());
        let want: Vec<bool> = ticks.iter().map(|t| t.intervened).collect();
        assert!(want.iter().any(|&v| v), "run {i}: the weak autopilot was never taken over from");
        assert!(want.iter().filter(|&&v| v).count() < want.len() / 2, "run {i}: the expert drove most of the run");
        // The person drives in mode 1, the autopilot in mode 2, and the car never leaves the path.
        for t in &ticks[30..] {
            assert_eq!(t.mode, if t.intervened { 1 } else { 2 });
        }
        assert_eq!(ticks.iter().filter(|t| !t.on_path).count(), 0, "run {i} left the path");
        let run = RunIndex::build(f, &map(), &DataConfig::default()).unwrap();
        let got: Vec<bool> = run.frames.iter().map(|f| f.intervened).collect();
        assert_eq!(got, want, "run {i}: the Bool topic does not read back as recorded");
        let iv = run.interventions().unwrap();
        let edges = want.windows(2).filter(|w| w[1] && !w[0]).count();
        assert_eq!((iv.takeovers, iv.frames), (edges, want.iter().filter(|&&v| v).count()));
        // Near an intervention: in it, or within the span after its end; not before it starts.
        let start = want.iter().position(|&v| v).unwrap();
        let end = start + want[start..].iter().position(|&v| !v).unwrap();
        assert!(run.near_intervention(start, 1.0) && run.near_intervention(end + 25, 1.0));
        assert!(!run.near_intervention(end + 35, 1.0) || want[end..end + 36].iter().any(|&v| v));
        assert!(!run.near_intervention(start - 1, 1.0));
    }
    // Without an intervention signal in the map there is nothing to report.
    let plain = RunIndex::build(&files[0], &TopicMap::default(), &DataConfig::default());
    assert!(plain.is_ok_and(|r| r.interventions().is_none()));
}

#[test]
fn inspect_reports_and_training_weights_the_windows_around_interventions() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let (ok, _, err) = drive(&["synth", "--interventions", "--out", runs.to_str().unwrap(), "--runs", "2", "--seconds", "20", "--seed", "3"]);
    assert!(ok, "{err}");
    let topics = configs().join("topics-interventions.toml");
    let (ok, out, err) = drive(&["inspect", runs.to_str().unwrap(), "--topics", topics.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert_eq!(out.matches("interventions: ").count(), 2, "{out}");
    assert!(out.contains("takeover(s), a person drove"), "{out}");

    // The dataset's weights: K around interventions, 1 elsewhere.
    let files: Vec<PathBuf> = drive::runs::dataset::find_runs(&runs).unwrap();
    let cfg = DataConfig { intervention_weight: 4.0, ..DataConfig::default() };
    let ds = Dataset::open(&files, &map(), &cfg).unwrap();
    let all: Vec<Sample> = ds.samples_of(&[0, 1]);
    let heavy = all.iter().filter(|s| ds.weight(**s) == 4.0).count();
    assert!(heavy > 0 && heavy < all.len() / 2, "{heavy} of {} windows weighted", all.len());
    assert!(all.iter().all(|s| [1.0, 4.0].contains(&ds.weight(*s))));

    // Training says how many windows it weights; the losses differ from unweighted training.
    let train = |k: &str, out: &Path| {
        drive(&[
            "--threads", "2", "train", "--model", "nvidia", "--data", runs.to_str().unwrap(), "--topics", topics.to_str().unwrap(), "--epochs", "2",
            "--samples-per-epoch", "32", "--intervention-weight", k, "--out", out.to_str().unwrap(),
        ])
    };
    let (ok, _, err) = train("4", &dir.path().join("w4"));
    assert!(ok, "{err}");
    assert!(err.contains("training windows lie in or within 1 s after an intervention; they weigh 4"), "{err}");
    let (ok, _, err) = train("1", &dir.path().join("w1"));
    assert!(ok, "{err}");
    let loss = |d: &str| std::fs::read_to_string(dir.path().join(d).join("metrics.csv")).unwrap().lines().nth(1).unwrap().split(',').nth(1).unwrap().to_string();
    assert_ne!(loss("w4"), loss("w1"), "weighting changed nothing");
    // A weight without a signal to weight by, or a weight of zero, is refused.
    let (ok, _, err) = drive(&["train", "--model", "nvidia", "--data", runs.to_str().unwrap(), "--intervention-weight", "4", "--out", dir.path().join("x").to_str().unwrap()]);
    assert!(!ok && err.contains("[intervention]"), "{err}");
    let (ok, _, err) = train("0", &dir.path().join("w0"));
    assert!(!ok && err.contains("intervention_weight must be a positive number"), "{err}");
}
