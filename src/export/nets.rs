//! The four nets as ONNX graphs, layer for layer as their burn `forward`s
//! (src/models), in inference form: dropout is gone, BatchNorm uses its
//! running statistics. Value and weight names are the burn module paths,
//! which are also the PyTorch `state_dict` names (see the README).

use anyhow::Result;

use super::graph::{Builder, Value};
use crate::models::blocks::{ConvAct, LinearAct};
use crate::models::fire::Fire;
use crate::models::frfcn::{EMBED, FrameCnn, Frfcn, HIDDEN, StepHead};
use crate::models::squeezefcn::{FireBody, SqueezeHead};
use crate::models::{FRAMES, Fcn, HEIGHT, Net, Nvidia, STEPS, SqueezeFcn, WIDTH};

fn conv_act(g: &mut Builder, x: &str, m: &ConvAct, name: &str) -> Result<Value> {
    let y = g.conv(x, &m.conv, &format!("{name}.conv"))?;
    let y = g.act(&y, m.act, name);
    match &m.bn {
        Some(bn) => g.batch_norm(&y, bn, &format!("{name}.bn")),
        None => Ok(y),
    }
}

fn linear_act(g: &mut Builder, x: &str, m: &LinearAct, name: &str) -> Result<Value> {
    let y = g.linear(x, &m.linear, &format!("{name}.linear"))?;
    let y = g.act(&y, m.act, name);
    match &m.bn {
        Some(bn) => g.batch_norm(&y, bn, &format!("{name}.bn")),
        None => Ok(y),
    }
}

fn fire(g: &mut Builder, x: &str, m: &Fire, name: &str) -> Result<Value> {
    let elu = crate::models::Act::Elu;
    let s = g.conv(x, &m.squeeze, &format!("{name}.squeeze"))?;
    let s = g.act(&s, elu, &format!("{name}.squeeze"));
    let a = g.conv(&s, &m.expand1, &format!("{name}.expand1"))?;
    let a = g.act(&a, elu, &format!("{name}.expand1"));
    let c = g.conv(&s, &m.expand3, &format!("{name}.expand3"))?;
    let c = g.act(&c, elu, &format!("{name}.expand3"));
    let cat = g.node("Concat", &format!("{name}.concat"), &[&a, &c], vec![super::graph::int("axis", 1)]);
    g.batch_norm(&cat, &m.bn, &format!("{name}.bn"))
}

fn fcn(g: &mut Builder, x: &str, m: &Fcn) -> Result<Value> {
    let x = conv_act(g, x, &m.c1, "c1")?; // 16 x 46 x 83
    let x = conv_act(g, &x, &m.c2, "c2")?;
    let x = conv_act(g, &x, &m.c3, "c3")?;
    let x = g.pool(&x, &m.pool3, "pool3"); // 24 x 23 x 41
    let x = conv_act(g, &x, &m.c4, "c4")?;
    let x = conv_act(g, &x, &m.c5, "c5")?;
    let x = g.pool(&x, &m.pool5, "pool5"); // 32 x 11 x 20
    let x = conv_act(g, &x, &m.c6, "c6")?;
    let x = conv_act(g, &x, &m.c7, "c7")?;
    let x = g.pool(&x, &m.pool7, "pool7"); // 48 x 5 x 10
    let x = conv_act(g, &x, &m.c8, "c8")?;
    let x = conv_act(g, &x, &m.c9, "c9")?; // 32 x 3 x 5
    let x = conv_act(g, &x, &m.c10, "c10")?; // 24 x 2 x 3
    let x = conv_act(g, &x, &m.c11, "c11")?; // 12 x 1 x 2
    Ok(g.reshape(&x, &[-1, STEPS as i64, 2], "steps"))
}

fn squeeze_head(g: &mut Builder, x: &str, m: &SqueezeHead, p: &str) -> Result<Value> {
    let x = conv_act(g, x, &m.h1, &format!("{p}.h1"))?;
    let x = conv_act(g, &x, &m.h2, &format!("{p}.h2"))?;
    let x = conv_act(g, &x, &m.h3, &format!("{p}.h3"))?;
    Ok(g.pool(&x, &m.pool, &format!("{p}.pool"))) // 16 x 23 x 41
}

fn fire_body(g: &mut Builder, x: &str, m: &FireBody, p: &str) -> Result<Value> {
    let x = fire(g, x, &m.f1, &format!("{p}.f1"))?;
    let x = fire(g, &x, &m.f2, &format!("{p}.f2"))?;
    let x = fire(g, &x, &m.f3, &format!("{p}.f3"))?;
    let x = g.pool(&x, &m.pool1, &format!("{p}.pool1")); // 32 x 11 x 20
    let x = fire(g, &x, &m.f4, &format!("{p}.f4"))?;
    let x = fire(g, &x, &m.f5, &format!("{p}.f5"))?;
    let x = fire(g, &x, &m.f6, &format!("{p}.f6"))?;
    let x = fire(g, &x, &m.f7, &format!("{p}.f7"))?;
    let x = g.pool(&x, &m.pool2, &format!("{p}.pool2")); // 64 x 5 x 10
    fire(g, &x, &m.f8, &format!("{p}.f8"))
}

fn squeezefcn(g: &mut Builder, x: &str, m: &SqueezeFcn) -> Result<Value> {
    let x = squeeze_head(g, x, &m.head, "head")?;
    let x = fire_body(g, &x, &m.body, "body")?;
    let x = conv_act(g, &x, &m.t1, "t1")?; // 48 x 3 x 5
    let x = conv_act(g, &x, &m.t2, "t2")?; // 32 x 2 x 3
    let x = conv_act(g, &x, &m.t3, "t3")?; // 12 x 1 x 2
    Ok(g.reshape(&x, &[-1, STEPS as i64, 2], "steps"))
}

/// `[M, 6, 94, 168]` -> `[M, 16, 1, 2]`.
fn frame_cnn(g: &mut Builder, x: &str, m: &FrameCnn) -> Result<Value> {
    let x = squeeze_head(g, x, &m.head, "cnn.head")?;
    let x = fire_body(g, &x, &m.body, "cnn.body")?;
    let x = conv_act(g, &x, &m.t1, "cnn.t1")?;
    let x = conv_act(g, &x, &m.t2, "cnn.t2")?;
    conv_act(g, &x, &m.t3, "cnn.t3")
}

/// `[R, 64]` -> `[R, 2]`.
fn step_head(g: &mut Builder, x: &str, m: &StepHead) -> Result<Value> {
    let x = g.batch_norm(x, &m.bn1, "head.bn1")?;
    let x = g.linear(&x, &m.fc1, "head.fc1")?;
    let x = g.act(&x, crate::models::Act::Elu, "head.fc1");
    let x = g.batch_norm(&x, &m.bn2, "head.bn2")?;
    let x = g.linear(&x, &m.fc2, "head.fc2")?;
    Ok(g.act(&x, crate::models::Act::Sigmoid, "head.fc2"))
}

/// Six embeddings `[N, 6, 32]` -> `[N, 12, 2]`: encoder, decoder on zeros, step head.
fn frfcn_predict(g: &mut Builder, emb: &str, m: &Frfcn) -> Result<Value> {
    let seq = g.transpose(emb, &[1, 0, 2], "encoder.input"); // [6, N, 32]
    let (_, h, c) = g.lstm(&seq, None, &m.encoder, "encoder")?; // [1, N, 64] each
    let zeros = g.zeros_like_batch(&h, STEPS as i64, 1, "decoder.input"); // [12, N, 1]
    let (y, _, _) = g.lstm(&zeros, Some((&h, &c)), &m.decoder, "decoder")?; // [12, 1, N, 64]
    let axes = g.const_i64("decoder.squeeze_axes", &[1]);
    let y = g.node("Squeeze", "decoder.output", &[&y, &axes], vec![]); // [12, N, 64]
    let y = g.transpose(&y, &[1, 0, 2], "decoder.batch_first"); // [N, 12, 64]
    let rows = g.reshape(&y, &[-1, HIDDEN as i64], "decoder.rows"); // [N*12, 64]
    let out = step_head(g, &rows, &m.head)?;
    Ok(g.reshape(&out, &[-1, STEPS as i64, 2], "steps"))
}

fn frfcn(g: &mut Builder, x: &str, m: &Frfcn) -> Result<Value> {
    let per_frame = g.reshape(x, &[-1, 6, HEIGHT as i64, WIDTH as i64], "frames_per_frame"); // [N*6, 6, 94, 168]
    let e = frame_cnn(g, &per_frame, &m.cnn)?;
    let emb = g.reshape(&e, &[-1, FRAMES as i64, EMBED as i64], "embeddings"); // [N, 6, 32]
    frfcn_predict(g, &emb, m)
}

fn nvidia(g: &mut Builder, x: &str, m: &Nvidia) -> Result<Value> {
    let x = conv_act(g, x, &m.c1, "c1")?; // 24 x 45 x 82
    let x = conv_act(g, &x, &m.c2, "c2")?; // 36 x 21 x 39
    let x = conv_act(g, &x, &m.c3, "c3")?; // 48 x 9 x 18
    let x = conv_act(g, &x, &m.c4, "c4")?; // 64 x 4 x 8
    let x = conv_act(g, &x, &m.c5, "c5")?; // 64 x 2 x 6
    let x = g.node("Flatten", "flatten", &[&x], vec![super::graph::int("axis", 1)]); // 768, channel-major
    let x = linear_act(g, &x, &m.fc1, "fc1")?;
    let x = linear_act(g, &x, &m.fc2, "fc2")?;
    let x = linear_act(g, &x, &m.fc3, "fc3")?;
    Ok(g.reshape(&x, &[-1, STEPS as i64, 2], "steps"))
}

/// The whole net: `frames` `[N, 36, 94, 168]` -> the last value, `[N, 12, 2]`.
pub fn whole(g: &mut Builder, x: &str, net: &Net) -> Result<Value> {
    match net {
        Net::Fcn(m) => fcn(g, x, m),
        Net::SqueezeFcn(m) => squeezefcn(g, x, m),
        Net::Frfcn(m) => frfcn(g, x, m),
        Net::Nvidia(m) => nvidia(g, x, m),
    }
}

/// F-RFCN's per-frame half: one stereo frame `[N, 6, 94, 168]` -> `[N, 32]`.
pub fn embed(g: &mut Builder, x: &str, m: &Frfcn) -> Result<Value> {
    let e = frame_cnn(g, x, &m.cnn)?;
    Ok(g.reshape(&e, &[-1, EMBED as i64], "embedding"))
}

/// F-RFCN's recurrent half: `[N, 6, 32]` -> `[N, 12, 2]`.
pub fn head(g: &mut Builder, emb: &str, m: &Frfcn) -> Result<Value> {
    frfcn_predict(g, emb, m)
}
