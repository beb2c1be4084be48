//! The binary as a user meets it.

use std::process::Command;

fn drive(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(args).output().expect("running drive");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn help_lists_every_subcommand() {
    let (ok, out, _) = drive(&["--help"]);
    assert!(ok);
    for cmd in ["models", "bench", "synth", "inspect", "train", "eval", "sim"] {
        assert!(out.lines().any(|l| l.trim_start().starts_with(cmd)), "--help lacks {cmd}:\n{out}");
    }
}

#[test]
fn models_json_has_the_four_exact_counts() {
    let (ok, out, err) = drive(&["models", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let got: Vec<(String, u64)> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["name"].as_str().unwrap().to_string(), m["params"].as_u64().unwrap()))
        .collect();
    let want = [("fcn", 91_044), ("squeezefcn", 99_912), ("frfcn", 121_054), ("nvidia", 372_022)];
    assert_eq!(got, want.map(|(n, p)| (n.to_string(), p)).to_vec());
}

#[test]
fn models_table_is_readable() {
    let (ok, out, _) = drive(&["models"]);
    assert!(ok);
    assert!(out.contains("F-RFCN") && out.contains("121054"), "{out}");
}

#[test]
fn bench_frfcn_json_reports_both_rates_and_threads() {
    let (ok, out, err) = drive(&["bench", "--model", "frfcn", "--threads", "2", "--iters", "2", "--warmup", "1", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["model"], "frfcn");
    assert_eq!(v["threads"], 2);
    assert!(v["fps"].as_f64().unwrap() > 0.0);
    // Streaming runs one CNN pass per step instead of six: it must be faster.
    assert!(v["streaming_fps"].as_f64().unwrap() > v["fps"].as_f64().unwrap(), "{v}");
}

#[test]
fn bench_rejects_an_unknown_model() {
    let (ok, _, err) = drive(&["bench", "--model", "resnet"]);
    assert!(!ok);
    assert!(err.contains("resnet") && err.contains("frfcn"), "{err}");
}

#[test]
fn subcommands_still_to_come_fail_clearly() {
    let (ok, _, err) = drive(&["sim", "--checkpoint", "models/frfcn"]);
    assert!(!ok);
    assert!(err.contains("not yet implemented") && err.contains("#6"), "{err}");
}
