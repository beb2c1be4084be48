//! Helpers shared by the integration tests that call an independent
//! Python checker (tests/*.py).

use std::path::PathBuf;
use std::process::Command;

/// The interpreter for the independent checks: $DRIVE_PYTHON (CI points it
/// at a venv with mcap, mcap-ros2-support, onnxruntime, onnx and numpy),
/// else python3.
pub fn python() -> PathBuf {
    std::env::var_os("DRIVE_PYTHON").map(PathBuf::from).unwrap_or_else(|| "python3".into())
}

/// Runs `tests/SCRIPT` with `args`: `None` (and a SKIPPED line) when there
/// is no interpreter or the script exits 77 (its packages are missing),
/// else its stdout; any other failure fails the test with what it printed.
pub fn run_checker(script: &str, args: &[&std::ffi::OsStr], needs: &str) -> Option<String> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests").join(script);
    let out = match Command::new(python()).arg(&path).args(args).output() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("SKIPPED: no Python interpreter ({}: {e}); install python3 with `pip install {needs}`", python().display());
            return None;
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let text = stdout.clone() + &String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(77) {
        eprintln!("SKIPPED: {}", text.trim());
        return None;
    }
    assert!(out.status.success(), "{script} failed:\n{text}");
    Some(stdout)
}
