use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use drive::device::DeviceKind;
use drive::export;
use drive::fsutil::write_atomic;
use drive::checkpoint;
use drive::topics::TopicMap;

#[derive(clap::Args, Debug)]
#[command(after_help = "The ONNX contract: input `frames` float32 [N, 36, 94, 168] (6 stereo frames 0.1 s apart, \
oldest first; channel = 6*frame + 3*camera + colour, left camera first; each camera resized to 168x94; \
pixel = u8/255 - 0.5), output `commands` float32 [N, 12, 2] in [0, 1] (steering, motor; step 0 is the \
command now, then 0.1 s apart). N is dynamic. Opset 17; BatchNorm in inference form; F-RFCN's LSTMs as ONNX \
LSTM. The checkpoint's model.json and the topic map's control ranges (value = min + command * (max - min)) \
are in the file's metadata_props.\n\n\
--streaming (frfcn) also writes OUT.embed.onnx (`frame` [N, 6, 94, 168] -> `embedding` [N, 32], once per new \
frame) and OUT.head.onnx (`embeddings` [N, 6, 32], the last six, oldest first -> `commands` [N, 12, 2]).\n\n\
--safetensors writes the weights under PyTorch state_dict names (docs/deploy.md, \"Weights for PyTorch\").")]
pub struct Args {
    /// The trained checkpoint (a folder with model.json and weights.bpk).
    #[arg(long, value_name = "DIR")]
    checkpoint: PathBuf,
    /// Write the whole net as one ONNX graph here.
    #[arg(long, value_name = "OUT.onnx")]
    onnx: Option<PathBuf>,
    /// frfcn: also write the per-frame and recurrent halves beside --onnx (OUT.embed.onnx, OUT.head.onnx).
    #[arg(long, requires = "onnx")]
    streaming: bool,
    /// Write the weights as safetensors under PyTorch state_dict names.
    #[arg(long, value_name = "OUT.safetensors")]
    safetensors: Option<PathBuf>,
    /// Topic map whose control ranges go into the metadata [default: the one the checkpoint was trained with].
    #[arg(long, value_name = "TOML")]
    topics: Option<PathBuf>,
}

/// `OUT.onnx` -> `OUT.<part>.onnx`.
fn part_path(onnx: &Path, part: &str) -> PathBuf {
    let stem = onnx.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    onnx.with_file_name(format!("{stem}.{part}.onnx"))
}

/// Outputs go only into folders that exist: a typo in a path is an error, not a new folder.
fn check_folder(path: &Path) -> Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !parent.is_dir() {
        bail!("cannot write {}: the folder {} does not exist", path.display(), parent.display());
    }
    Ok(())
}

pub fn execute(a: Args, device: DeviceKind) -> Result<()> {
    if a.onnx.is_none() && a.safetensors.is_none() {
        bail!("nothing to export: give --onnx OUT.onnx and/or --safetensors OUT.safetensors");
    }
    let (net, meta) = drive::checkpoint::load(&a.checkpoint, &device.device())?;
    let map = match &a.topics {
        Some(p) => TopicMap::load(p)?,
        None => checkpoint::topics(&a.checkpoint, &meta)?,
    };
    // Everything is built in memory first, so a failure leaves no file behind.
    let mut files: Vec<(PathBuf, Vec<u8>, &str)> = Vec::new();
    if let Some(p) = &a.onnx {
        files.push((p.clone(), export::onnx(&net, &meta, &map)?, "one graph: frames [N,36,94,168] -> commands [N,12,2]"));
        if a.streaming {
            let (embed, head) = export::onnx_streaming(&net, &meta, &map)?;
            files.push((part_path(p, "embed"), embed, "per frame: frame [N,6,94,168] -> embedding [N,32]"));
            files.push((part_path(p, "head"), head, "recurrent head: embeddings [N,6,32] -> commands [N,12,2]"));
        }
    }
    if let Some(p) = &a.safetensors {
        files.push((p.clone(), export::safetensors(&net, &meta, &map)?, "weights under PyTorch state_dict names"));
    }
    for (p, _, _) in &files {
        check_folder(p)?;
    }
    for (p, bytes, what) in &files {
        write_atomic(p, bytes)?;
        println!("wrote {} ({:.1} KB): {what}", p.display(), bytes.len() as f64 / 1e3);
    }
    let unit = |name: &str, c: &drive::topics::ControlTopic| {
        format!("{name} = {} + command * ({} - {}) ({} {})", c.min, c.max, c.min, c.topic, c.field)
    };
    println!("{} ({} params); {}; {}", meta.model.kind.paper_name(), meta.params, unit("steering", &map.steering), unit("motor", &map.motor));
    Ok(())
}
