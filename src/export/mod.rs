//! A trained net out of drive: an ONNX file (ONNX Runtime, TensorRT, a
//! ROS 2 node) and its weights under PyTorch `state_dict` names
//! (safetensors). burn has no ONNX export, so the graph is written here:
//! [`nets`] lays out each net with the [`graph`] builder, and the protobuf
//! messages are a hand-declared subset of onnx.proto ([`onnx_proto`],
//! encoded by prost).

pub mod graph;
pub mod nets;
pub mod onnx_proto;

use std::collections::HashMap;

use anyhow::{Context, Result, bail};
use burn::module::Module;
use prost::Message;

use self::graph::{Builder, TorchData, TorchTensor, value_info};
use self::onnx_proto::{ModelProto, OperatorSetIdProto, StringStringEntryProto};
use crate::checkpoint::Meta;
use crate::models::frfcn::EMBED;
use crate::models::{CHANNELS, FRAMES, HEIGHT, Net, STEPS, WIDTH};
use crate::topics::{ControlTopic, TopicMap};

/// ONNX opset the graphs are written against (LSTM 14, BatchNormalization 15, Squeeze 13).
const OPSET: i64 = 17;
/// ONNX IR version 8: opset 17 needs at least IR 8, and ONNX Runtime 1.14 and later read it.
const IR_VERSION: i64 = 8;

/// What a user needs to feed the net and read its output, as key-value
/// pairs: written into every ONNX file's `metadata_props` and the
/// safetensors header.
pub fn contract(meta: &Meta, map: &TopicMap) -> Result<Vec<(String, String)>> {
    let control = |c: &ControlTopic| {
        serde_json::json!({
            "topic": c.topic, "field": c.field, "min": c.min, "max": c.max,
            "to_units": format!("value = {} + command * ({} - {})", c.min, c.max, c.min),
        })
        .to_string()
    };
    let timing = meta.scoring.as_ref().and_then(|s| s.timing).unwrap_or_default();
    Ok(vec![
        ("drive.net".into(), meta.model.kind.name().into()),
        ("drive.params".into(), meta.params.to_string()),
        ("drive.model_json".into(), serde_json::to_string(meta)?),
        (
            "drive.input".into(),
            format!(
                "frames: float32 [N, {CHANNELS}, {HEIGHT}, {WIDTH}]; channel = 6*frame + 3*camera + colour \
                 (camera 0 = left, colour R,G,B; frames oldest first, {FRAMES} frames {}, picked by their stamps \
                 as in training); each camera resized to \
                 {WIDTH}x{HEIGHT} (triangle filter); pixel = u8 / 255 - 0.5",
                timing.describe()
            ),
        ),
        (
            "drive.output".into(),
            format!(
                "commands: float32 [N, {STEPS}, 2] in [0, 1]; [n, k] = (steering, motor) k * {} s ahead; \
                 step 0 is the command to send now",
                timing.step_s
            ),
        ),
        ("drive.steering".into(), control(&map.steering)),
        ("drive.motor".into(), control(&map.motor)),
        ("drive.topics".into(), serde_json::to_string(map)?),
    ])
}

fn model_bytes(graph: onnx_proto::GraphProto, doc: &str, props: &[(String, String)]) -> Vec<u8> {
    let model = ModelProto {
        ir_version: Some(IR_VERSION),
        producer_name: Some("drive".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        doc_string: Some(doc.into()),
        graph: Some(graph),
        opset_import: vec![OperatorSetIdProto { domain: Some(String::new()), version: Some(OPSET) }],
        metadata_props: props
            .iter()
            .map(|(k, v)| StringStringEntryProto { key: Some(k.clone()), value: Some(v.clone()) })
            .collect(),
    };
    model.encode_to_vec()
}

/// The whole net as one ONNX graph: `frames` `[N, 36, 94, 168]` -> `commands` `[N, 12, 2]`.
pub fn onnx(net: &Net, meta: &Meta, map: &TopicMap) -> Result<Vec<u8>> {
    let (graph, _) = whole_graph(net)?;
    let doc = format!("drive {} ({} trainable parameters): recorded frames in, steering and motor commands out", meta.model.kind.paper_name(), meta.params);
    Ok(model_bytes(graph, &doc, &contract(meta, map)?))
}

fn whole_graph(net: &Net) -> Result<(onnx_proto::GraphProto, Vec<TorchTensor>)> {
    let net = net.valid();
    let (mut g, x) = Builder::new("frames", "commands");
    let y = nets::whole(&mut g, &x, &net)?;
    let input = value_info("frames", &[None, Some(CHANNELS), Some(HEIGHT), Some(WIDTH)]);
    let output = value_info("commands", &[None, Some(STEPS), Some(2)]);
    Ok(g.finish(net.kind().name(), input, output, &y))
}

/// F-RFCN as a car runs it: `embed` (one stereo frame `[N, 6, 94, 168]` ->
/// `embedding` `[N, 32]`, once per new frame) and `head` (the last six
/// embeddings, oldest first, `[N, 6, 32]` -> `commands` `[N, 12, 2]`).
pub fn onnx_streaming(net: &Net, meta: &Meta, map: &TopicMap) -> Result<(Vec<u8>, Vec<u8>)> {
    let Net::Frfcn(m) = net.valid() else {
        bail!("--streaming is for frfcn, whose per-frame CNN can run once per frame; this checkpoint holds {}", net.kind());
    };
    let mut props = contract(meta, map)?;
    let (mut g, x) = Builder::new("frame", "embedding");
    let e = nets::embed(&mut g, &x, &m)?;
    let (eg, _) = g.finish(
        "frfcn_embed",
        value_info("frame", &[None, Some(6), Some(HEIGHT), Some(WIDTH)]),
        value_info("embedding", &[None, Some(EMBED)]),
        &e,
    );
    props.push(("drive.part".into(), "embed: frame [N, 6, 94, 168] (left RGB, right RGB of one stereo frame) -> embedding [N, 32]".into()));
    let embed = model_bytes(eg, "F-RFCN per-frame CNN: run once per new stereo frame, keep the last six embeddings", &props);

    let (mut g, x) = Builder::new("embeddings", "commands");
    let y = nets::head(&mut g, &x, &m)?;
    let (hg, _) = g.finish(
        "frfcn_head",
        value_info("embeddings", &[None, Some(FRAMES), Some(EMBED)]),
        value_info("commands", &[None, Some(STEPS), Some(2)]),
        &y,
    );
    props.pop();
    props.push(("drive.part".into(), "head: embeddings [N, 6, 32] (the last six frames' embeddings, oldest first) -> commands [N, 12, 2]".into()));
    let head = model_bytes(hg, "F-RFCN encoder and decoder LSTMs and step head, over the last six embeddings", &props);
    Ok((embed, head))
}

/// The net's weights as PyTorch holds them (`state_dict` names, shapes and layouts).
pub fn state_dict(net: &Net) -> Result<Vec<TorchTensor>> {
    Ok(whole_graph(net)?.1)
}

/// The state dict as a safetensors file, with the contract in its `__metadata__`.
pub fn safetensors(net: &Net, meta: &Meta, map: &TopicMap) -> Result<Vec<u8>> {
    use safetensors::tensor::{Dtype, TensorView};
    let tensors = state_dict(net)?;
    let bytes: Vec<(String, Vec<usize>, Dtype, Vec<u8>)> = tensors
        .into_iter()
        .map(|t| {
            let (dtype, b) = match t.data {
                TorchData::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                TorchData::I64(v) => (Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            };
            (t.name, t.shape, dtype, b)
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, s, d, b)| Ok((n.clone(), TensorView::new(*d, s.clone(), b).with_context(|| format!("tensor {n}"))?)))
        .collect::<Result<Vec<_>>>()?;
    let info: HashMap<String, String> = contract(meta, map)?.into_iter().collect();
    safetensors::serialize(views, Some(info)).map_err(|e| anyhow::anyhow!("writing safetensors: {e}"))
}
