//! `drive synth` as a user runs it, and its files as other tools read them.

mod common;

use std::path::Path;
use std::process::Command;

use drive::sim::{self, Condition, SynthOptions};

fn drive(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive")
}

fn small(seed: u64) -> SynthOptions {
    SynthOptions { runs: 2, seconds: 4.0, seed, conditions: vec![Condition::Day, Condition::Night], ..SynthOptions::default() }
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let fa = sim::synth(&small(3), a.path(), false).unwrap();
    let fb = sim::synth(&small(3), b.path(), false).unwrap();
    let fc = sim::synth(&small(4), c.path(), false).unwrap();
    assert_eq!(fa.len(), 2);
    for ((x, y), z) in fa.iter().zip(&fb).zip(&fc) {
        let (x, y, z) = (std::fs::read(x).unwrap(), std::fs::read(y).unwrap(), std::fs::read(z).unwrap());
        assert!(x == y, "same options gave different bytes");
        assert!(x != z, "another seed gave the same bytes");
    }
}

#[test]
fn an_independent_reader_decodes_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let files = sim::synth(&small(5), dir.path(), false).unwrap();
    let args: Vec<&std::ffi::OsStr> = files.iter().map(|f| f.as_os_str()).collect();
    let Some(text) = common::run_checker("mcap_independent.py", &args, "mcap mcap-ros2-support") else { return };
    assert!(text.contains("OK: 1680 messages"), "{text}");
}

#[test]
fn cli_writes_runs_and_a_preview() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("runs");
    let o = drive(&["synth", "--out", out.to_str().unwrap(), "--runs", "2", "--seconds", "2", "--seed", "9"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listed: Vec<String> = String::from_utf8_lossy(&o.stdout).lines().map(String::from).collect();
    assert_eq!(listed.len(), 2);
    assert!(listed[0].ends_with("run-000-day-ccw.mcap") && listed[1].ends_with("run-001-dusk-cw.mcap"), "{listed:?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("MB per minute"));
    let png = dir.path().join("sheet.png");
    let o = drive(&["synth", "--preview", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&png).unwrap();
    // 4 conditions x (168 * 3 + gap) wide... 4 columns of 3x-zoomed frames, 4 rows.
    assert_eq!((img.width(), img.height()), (4 * (168 * 3 + 4), 4 * (94 * 3 + 4)));
    let no_out = drive(&["synth"]);
    assert!(!no_out.status.success());
    let bad = drive(&["synth", "--out", out.to_str().unwrap(), "--conditions", "fog"]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("fog"));
}

#[test]
fn default_dataset_is_built_once_and_reused() {
    let cache = tempfile::tempdir().unwrap();
    let opts = SynthOptions { runs: 1, seconds: 2.0, ..SynthOptions::default() };
    let dir = sim::default_dataset(cache.path(), "tiny", &opts, false).unwrap();
    let run = dir.join("run-000-day-ccw.mcap");
    let first = std::fs::metadata(&run).unwrap().modified().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let again = sim::default_dataset(cache.path(), "tiny", &opts, false).unwrap();
    assert_eq!(dir, again);
    assert_eq!(std::fs::metadata(&run).unwrap().modified().unwrap(), first, "rebuilt instead of reused");
    let names: Vec<_> = std::fs::read_dir(cache.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("tiny")], "temporary folders left behind");
}

#[test]
fn a_second_synthesis_waits_for_the_first_and_stale_temporaries_go() {
    let cache = tempfile::tempdir().unwrap();
    let opts = SynthOptions { runs: 1, seconds: 2.0, ..SynthOptions::default() };
    // A temporary folder a killed synthesis left, and a live holder of the lock.
    let stale = cache.path().join(".tiny.tmp-999999");
    std::fs::create_dir_all(&stale).unwrap();
    std::fs::write(stale.join("run-000-day-ccw.mcap"), b"half a run").unwrap();
    let held = drive::fsutil::ProcessLock::take(&cache.path().join(".tiny.lock")).unwrap().expect("lock free");
    let waiter = {
        let (c, o) = (cache.path().to_path_buf(), opts.clone());
        std::thread::spawn(move || sim::default_dataset(&c, "tiny", &o, false).unwrap())
    };
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert!(!waiter.is_finished() && !cache.path().join("tiny").exists(), "synthesized while another process held the lock");
    // A second take while it is held names the holder.
    let again = drive::fsutil::ProcessLock::take(&cache.path().join(".tiny.lock")).unwrap();
    assert!(again.is_err_and(|h| h.pid == std::process::id().to_string()));
    drop(held);
    let dir = waiter.join().unwrap();
    assert!(dir.join("COMPLETE").is_file());
    let names: Vec<_> = std::fs::read_dir(cache.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("tiny")], "lock or temporary folders left behind");
}

/// Run as a child by the test below: builds a small set into the cache named by SYNTH_CACHE.
#[test]
fn synth_child() {
    let Ok(cache) = std::env::var("SYNTH_CACHE") else { return };
    sim::default_dataset(Path::new(&cache), "resume", &resumable(), false).unwrap();
}

fn resumable() -> SynthOptions {
    SynthOptions { runs: 6, seconds: 4.0, seed: 3, conditions: vec![Condition::Day, Condition::Night], ..SynthOptions::default() }
}

/// A build killed with SIGKILL part-way resumes from the runs it wrote,
/// and the set equals one built in one go, byte for byte.
#[test]
fn a_killed_build_resumes_and_equals_one_built_in_one_go() {
    let cache = tempfile::tempdir().unwrap();
    let partial = cache.path().join(".resume.partial");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "synth_child", "--nocapture", "--test-threads", "1"])
        .env("SYNTH_CACHE", cache.path())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let whole = |d: &Path| std::fs::read_dir(d).map_or(0, |r| r.flatten().filter(|e| e.file_name().to_string_lossy().ends_with(".mcap") && !e.file_name().to_string_lossy().starts_with('.')).count());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while whole(&partial) < 2 && std::time::Instant::now() < deadline && child.try_wait().unwrap().is_none() {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let kept = whole(&partial);
    assert!((2..6).contains(&kept) && !cache.path().join("resume").exists(), "killed with {kept} of 6 runs written");
    let kept_bytes = std::fs::read(partial.join("run-000-day-ccw.mcap")).unwrap();
    let dir = sim::default_dataset(cache.path(), "resume", &resumable(), false).unwrap();
    assert_eq!(std::fs::read(dir.join("run-000-day-ccw.mcap")).unwrap(), kept_bytes, "a kept run was synthesized again");
    let fresh = tempfile::tempdir().unwrap();
    let one_go = sim::synth(&resumable(), fresh.path(), false).unwrap();
    for f in &one_go {
        let name = f.file_name().unwrap();
        assert!(std::fs::read(f).unwrap() == std::fs::read(dir.join(name)).unwrap(), "{name:?} differs from one built in one go");
    }
    let names: Vec<_> = std::fs::read_dir(cache.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("resume")], "temporary folders left behind");
}

#[test]
fn fixtures_regenerate_byte_for_byte() {
    // data-fixtures/README.md's command: if this fails, the recorder's output
    // changed and the fixtures (and their README hashes) must be regenerated.
    let dir = tempfile::tempdir().unwrap();
    let opts = SynthOptions {
        runs: 2,
        seconds: 6.0,
        seed: 7,
        conditions: vec![Condition::Day, Condition::Night],
        jpeg_quality: 75,
        ..SynthOptions::default()
    };
    let files = sim::synth(&opts, dir.path(), false).unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fixtures");
    for f in files {
        let name = f.file_name().unwrap();
        let want = std::fs::read(fixtures.join(name)).unwrap();
        assert!(std::fs::read(&f).unwrap() == want, "{} differs from the fixture", name.to_string_lossy());
    }
}
