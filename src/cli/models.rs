use std::io::Write;

use anyhow::Result;
use drive::device::DeviceKind;
use drive::models::{ModelInfo, ModelKind};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print a JSON array instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn execute(args: Args, device: DeviceKind) -> Result<()> {
    let device = device.device();
    let infos: Vec<ModelInfo> = ModelKind::ALL.iter().map(|&k| ModelInfo::of(k, &device)).collect();
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&infos)?)?;
        return Ok(());
    }
    let shape = |s: &[usize]| s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join("x");
    writeln!(out, "{:<11} {:<11} {:>8} {:>10} {:>15} {:>13} {:>8}", "name", "paper", "params", "MMAC/fwd", "MMAC/streamed", "input", "output")?;
    for i in &infos {
        let streamed = i.streaming_macs.map_or("-".to_string(), |m| format!("{:.1}", m as f64 / 1e6));
        writeln!(
            out,
            "{:<11} {:<11} {:>8} {:>10.1} {:>15} {:>13} {:>8}",
            i.name,
            i.paper_name,
            i.params,
            i.macs as f64 / 1e6,
            streamed,
            shape(&i.input),
            shape(&i.output)
        )?;
    }
    writeln!(out, "\nparams: trainable weights and biases (BatchNorm running statistics not counted).")?;
    writeln!(out, "MMAC/fwd: million multiply-adds of one batch-1 forward pass over a 6-frame window.")?;
    writeln!(out, "MMAC/streamed: F-RFCN per control step with the 5 older frame embeddings cached.")?;
    Ok(())
}
