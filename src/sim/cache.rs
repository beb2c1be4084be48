//! The built-in data sets: what they are, and where they are kept. Each is
//! synthesized once into the cache folder and found there afterwards.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::fsutil::ProcessLock;

use super::render::Condition;
use super::synth::{SynthOptions, synth_named};

/// The data set `drive train` uses when given no `--data`.
fn default_options() -> SynthOptions {
    SynthOptions {
        runs: 16,
        seconds: 60.0,
        seed: 2026,
        conditions: vec![Condition::Day, Condition::Day, Condition::Dusk, Condition::Night],
        ..SynthOptions::default()
    }
}

/// A built-in data set: its cache folder name and how it is synthesized.
/// The name's version changes whenever the world changes, so that an old
/// cache is rebuilt, never mixed with new runs: v1's expert drew a cruise
/// speed per run that no frame showed; v2's speed follows the road in sight
/// and the light (`sim::expert`); v3 records the expert's intent, not the
/// drifting, wobbling command that moves the car.
pub fn builtin_options(b: crate::runs::config::Builtin) -> (&'static str, SynthOptions) {
    match b {
        crate::runs::config::Builtin::Default => ("default-v3", default_options()),
        crate::runs::config::Builtin::Large => (
            "large-v3",
            SynthOptions {
                runs: 24,
                seconds: 300.0,
                seed: 2027,
                conditions: vec![Condition::Day, Condition::Day, Condition::Dusk, Condition::Night],
                ..SynthOptions::default()
            },
        ),
    }
}

/// The built-in data set `b`, synthesized into the cache folder on first use.
pub fn builtin_dataset(b: crate::runs::config::Builtin, show_progress: bool) -> Result<PathBuf> {
    let (name, opts) = builtin_options(b);
    default_dataset(&cache_dir(), name, &opts, show_progress)
}

/// Where built-in set `b` is (or will be) in the cache, without making it.
pub fn builtin_dir(b: crate::runs::config::Builtin) -> PathBuf {
    cache_dir().join(builtin_options(b).0)
}

/// The runs `names` of built-in set `b`: from the whole set where it is in
/// the cache, else each synthesized alone (a few seconds of CPU per second
/// recorded) into `<cache>/<set>-runs/`. What scoring a checkpoint needs.
pub fn builtin_runs(b: crate::runs::config::Builtin, names: &[String], show_progress: bool) -> Result<PathBuf> {
    let (name, opts) = builtin_options(b);
    let cache = cache_dir();
    let full = cache.join(name);
    if full.join("COMPLETE").is_file() && names.iter().all(|n| full.join(n).is_file()) {
        return Ok(full);
    }
    let dir = cache.join(format!("{name}-runs"));
    if show_progress {
        eprintln!("drive: synthesizing {} held-out run(s) of the built-in set {name} into {} (once)", names.len(), dir.display());
    }
    super::synth::synth_named(&opts, names, &dir, show_progress)?;
    Ok(dir)
}

/// Where the default data set lives: `$DRIVE_CACHE`, else `$XDG_CACHE_HOME/drive`, else `~/.cache/drive`.
fn cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("DRIVE_CACHE") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(d).join("drive");
    }
    std::env::var_os("HOME").map(PathBuf::from).unwrap_or_else(std::env::temp_dir).join(".cache").join("drive")
}

/// Synthesizes `opts` into `cache/<name>` once and returns that folder; later
/// calls find it complete and return at once. Built in a temporary folder
/// and renamed, so an interrupted build is never mistaken for a finished one.
pub fn default_dataset(cache: &Path, name: &str, opts: &SynthOptions, show_progress: bool) -> Result<PathBuf> {
    let dir = cache.join(name);
    let stamp = dir.join("COMPLETE");
    if stamp.is_file() {
        return Ok(dir);
    }
    std::fs::create_dir_all(cache).with_context(|| format!("creating {}", cache.display()))?;
    // One process synthesizes, the others wait for it: two table shards
    // started together each synthesized the large set, twice the work.
    let lock = cache.join(format!(".{name}.lock"));
    let mut told = false;
    let _lock = loop {
        match ProcessLock::take(&lock)? {
            Ok(l) => break l,
            Err(held) => {
                if show_progress && !told {
                    eprintln!("drive: waiting for another drive to finish synthesizing {name} ({held})");
                    told = true;
                }
                std::thread::sleep(std::time::Duration::from_secs(2));
            }
        }
        if stamp.is_file() {
            return Ok(dir);
        }
    };
    if stamp.is_file() {
        return Ok(dir);
    }
    if show_progress {
        eprintln!(
            "drive: synthesizing the built-in data set {name} into {} ({} runs x {} s, once, on {} thread(s))",
            dir.display(),
            opts.runs,
            opts.seconds,
            rayon::current_num_threads()
        );
    }
    // Holding the lock, a temporary folder of an older build's kind was
    // left by a process that died (up to the whole set, 1.4 GB for large).
    let prefix = format!(".{name}.tmp-");
    for e in std::fs::read_dir(cache).with_context(|| format!("reading {}", cache.display()))?.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    // A build killed part-way (kill -9, a node that died) left its whole
    // runs in the partial folder (each run is written under a temporary
    // name and renamed): they are kept and only the rest synthesized. The
    // half-written run of the killed process is removed.
    let tmp = cache.join(format!(".{name}.partial"));
    if let Ok(entries) = std::fs::read_dir(&tmp) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().contains(".tmp-") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let names: Vec<String> = (0..opts.runs).map(|i| opts.run(i).file_name()).collect();
    let kept = names.iter().filter(|n| tmp.join(n.as_str()).is_file()).count();
    if show_progress && kept > 0 {
        eprintln!("drive: resuming an interrupted build: {kept} of {} runs are already in {}", names.len(), tmp.display());
    }
    // On the threads `--threads` gave the process (rayon's global pool;
    // by default the CPUs its affinity and cgroup allow): a job given one
    // CPU keeps to it. The frames are the same on any number of threads.
    let files = synth_named(opts, &names, &tmp, show_progress)?;
    let done = tmp.join("COMPLETE");
    std::fs::write(&done, format!("{} runs\n", files.len())).with_context(|| format!("writing {}", done.display()))?;
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("removing the incomplete {}", dir.display()))?;
    }
    std::fs::rename(&tmp, &dir).with_context(|| format!("renaming {} to {}", tmp.display(), dir.display()))?;
    Ok(dir)
}

