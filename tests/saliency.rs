//! Saliency that means something: `drive saliency` on the shipped nets over
//! 200 windows of held-out tracks. The deletion check (the most salient 5%
//! of pixels greyed move the steering more than 5% at random), the edge
//! mass above the edges' share, and Adebayo et al.'s randomisation check
//! where it holds (docs/saliency.md has the figures and where it does not),
//! and the input-gradient cross-check beside it.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_shipped_nets_saliency_finds_the_edges_and_moves_the_steering() {
    let png = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_drive"));
    cmd.args(["--threads", "2", "saliency", "--json", "--frames", "200", "--png"]).arg(png.path());
    for net in ["fcn", "squeezefcn", "frfcn", "nvidia"] {
        cmd.arg("--checkpoint").arg(root().join("models").join(net));
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let figs: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(figs.len(), 4);
    for f in &figs {
        let g = |k: &str| f[k].as_f64().unwrap();
        let net = f["net"].as_str().unwrap();
        assert_eq!(f["frames"].as_u64(), Some(200), "{f}");
        assert!(g("edge_share") > 0.02 && g("edge_share") < 0.3, "{net}: edge pixels {:.3} of the image", g("edge_share"));
        assert!(g("edge_ratio") > 1.3, "{net}: saliency mass on the edges only {:.2}x their share", g("edge_ratio"));
        assert!(g("deletion_salient") > 3.0 * g("deletion_random"), "{net}: deletion {:.4} vs random {:.4}", g("deletion_salient"), g("deletion_random"));
        // The cross-check, input gradient x input: on the edges well above their share, well above a
        // fresh net's map for every net (where VisualBackProp's is not), and deletion above random.
        assert!(g("gradient_edge_ratio") > 2.0, "{net}: gradient x input on the edges only {:.2}x", g("gradient_edge_ratio"));
        assert!(
            g("gradient_edge_ratio") > g("gradient_random_init_edge_ratio") + 0.7,
            "{net}: gradient x input {:.2}x trained vs {:.2}x fresh",
            g("gradient_edge_ratio"),
            g("gradient_random_init_edge_ratio")
        );
        assert!(g("gradient_deletion_salient") > 3.0 * g("deletion_random"), "{net}: gradient deletion {:.4} vs random {:.4}", g("gradient_deletion_salient"), g("deletion_random"));
        // The randomisation check holds for the two nets whose trained maps sit well above a fresh net's.
        if net.ends_with("/fcn") || net.ends_with("squeezefcn") {
            assert!(g("edge_ratio") > g("random_init_edge_ratio") + 0.3, "{net}: {:.2}x trained vs {:.2}x fresh", g("edge_ratio"), g("random_init_edge_ratio"));
        }
    }
    let pngs = std::fs::read_dir(png.path()).unwrap().count();
    assert_eq!(pngs, 4 * 8 * 2, "8 windows x (saliency, edges) per net");
}

#[test]
fn saliency_rejects_a_blank_share_outside_zero_to_one() {
    let out = Command::new(env!("CARGO_BIN_EXE_drive")).args(["saliency", "--checkpoint", "models/fcn", "--blank", "1.5"]).current_dir(root()).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--blank 1.5"), "{}", String::from_utf8_lossy(&out.stderr));
}
