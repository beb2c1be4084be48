//! The nets' convolutional layers as a sequence of layer groups, for
//! anything that re-expresses a net outside burn: the ONNX exporter
//! (`crate::export`) and the inference plan (`crate::plan`) implement
//! [`Lower`], and the walks below visit each net once, layer for layer as
//! its `forward` (in inference form: no dropout). F-RFCN's recurrent half
//! is small and each target writes it its own way.

use anyhow::Result;

use super::blocks::{ConvAct, LinearAct, Pool};
use super::fire::Fire;
use super::frfcn::FrameCnn;
use super::squeezefcn::{FireBody, SqueezeHead};
use super::{Fcn, Net, Nvidia, SqueezeFcn};

/// A target the layer groups are lowered to. `V` names a value (an ONNX
/// value name, a plan buffer).
pub trait Lower {
    type V;
    /// conv -> activation -> BatchNorm (if any).
    fn conv_act(&mut self, x: &Self::V, m: &ConvAct, name: &str) -> Result<Self::V>;
    fn pool(&mut self, x: &Self::V, p: &Pool, name: &str) -> Result<Self::V>;
    /// squeeze -> ELU, then expand 1x1 and 3x3 -> ELU each, concatenated, BatchNorm.
    fn fire(&mut self, x: &Self::V, m: &Fire, name: &str) -> Result<Self::V>;
    /// `[N, C, H, W]` -> `[N, C*H*W]`, channel-major.
    fn flatten(&mut self, x: &Self::V, name: &str) -> Result<Self::V>;
    /// Linear -> activation -> BatchNorm1d (if any).
    fn linear_act(&mut self, x: &Self::V, m: &LinearAct, name: &str) -> Result<Self::V>;
    /// The last layer's output read as `[N, 12, 2]`.
    fn steps(&mut self, x: &Self::V) -> Result<Self::V>;
}

/// FCN, SqueezeFCN or Nvidia*: `[N, 36, 94, 168]` -> `[N, 12, 2]`. F-RFCN
/// is not a single feed-forward stack: use [`frame_cnn`] and its own head.
pub fn feed_forward<L: Lower>(g: &mut L, x: &L::V, net: &Net) -> Result<Option<L::V>> {
    Ok(Some(match net {
        Net::Fcn(m) => fcn(g, x, m)?,
        Net::SqueezeFcn(m) => squeezefcn(g, x, m)?,
        Net::Nvidia(m) => nvidia(g, x, m)?,
        Net::Frfcn(_) => return Ok(None),
    }))
}

fn fcn<L: Lower>(g: &mut L, x: &L::V, m: &Fcn) -> Result<L::V> {
    let x = g.conv_act(x, &m.c1, "c1")?; // 16 x 46 x 83
    let x = g.conv_act(&x, &m.c2, "c2")?;
    let x = g.conv_act(&x, &m.c3, "c3")?;
    let x = g.pool(&x, &m.pool3, "pool3")?; // 24 x 23 x 41
    let x = g.conv_act(&x, &m.c4, "c4")?;
    let x = g.conv_act(&x, &m.c5, "c5")?;
    let x = g.pool(&x, &m.pool5, "pool5")?; // 32 x 11 x 20
    let x = g.conv_act(&x, &m.c6, "c6")?;
    let x = g.conv_act(&x, &m.c7, "c7")?;
    let x = g.pool(&x, &m.pool7, "pool7")?; // 48 x 5 x 10
    let x = g.conv_act(&x, &m.c8, "c8")?;
    let x = g.conv_act(&x, &m.c9, "c9")?; // 32 x 3 x 5
    let x = g.conv_act(&x, &m.c10, "c10")?; // 24 x 2 x 3
    let x = g.conv_act(&x, &m.c11, "c11")?; // 12 x 1 x 2
    g.steps(&x)
}

fn squeeze_head<L: Lower>(g: &mut L, x: &L::V, m: &SqueezeHead, p: &str) -> Result<L::V> {
    let x = g.conv_act(x, &m.h1, &format!("{p}.h1"))?;
    let x = g.conv_act(&x, &m.h2, &format!("{p}.h2"))?;
    let x = g.conv_act(&x, &m.h3, &format!("{p}.h3"))?;
    g.pool(&x, &m.pool, &format!("{p}.pool")) // 16 x 23 x 41
}

fn fire_body<L: Lower>(g: &mut L, x: &L::V, m: &FireBody, p: &str) -> Result<L::V> {
    let x = g.fire(x, &m.f1, &format!("{p}.f1"))?;
    let x = g.fire(&x, &m.f2, &format!("{p}.f2"))?;
    let x = g.fire(&x, &m.f3, &format!("{p}.f3"))?;
    let x = g.pool(&x, &m.pool1, &format!("{p}.pool1"))?; // 32 x 11 x 20
    let x = g.fire(&x, &m.f4, &format!("{p}.f4"))?;
    let x = g.fire(&x, &m.f5, &format!("{p}.f5"))?;
    let x = g.fire(&x, &m.f6, &format!("{p}.f6"))?;
    let x = g.fire(&x, &m.f7, &format!("{p}.f7"))?;
    let x = g.pool(&x, &m.pool2, &format!("{p}.pool2"))?; // 64 x 5 x 10
    g.fire(&x, &m.f8, &format!("{p}.f8"))
}

fn squeezefcn<L: Lower>(g: &mut L, x: &L::V, m: &SqueezeFcn) -> Result<L::V> {
    let x = squeeze_head(g, x, &m.head, "head")?;
    let x = fire_body(g, &x, &m.body, "body")?;
    let x = g.conv_act(&x, &m.t1, "t1")?; // 48 x 3 x 5
    let x = g.conv_act(&x, &m.t2, "t2")?; // 32 x 2 x 3
    let x = g.conv_act(&x, &m.t3, "t3")?; // 12 x 1 x 2
    g.steps(&x)
}

/// F-RFCN's per-frame CNN: `[M, 6, 94, 168]` -> `[M, 16, 1, 2]`.
pub fn frame_cnn<L: Lower>(g: &mut L, x: &L::V, m: &FrameCnn) -> Result<L::V> {
    let x = squeeze_head(g, x, &m.head, "cnn.head")?;
    let x = fire_body(g, &x, &m.body, "cnn.body")?;
    let x = g.conv_act(&x, &m.t1, "cnn.t1")?;
    let x = g.conv_act(&x, &m.t2, "cnn.t2")?;
    g.conv_act(&x, &m.t3, "cnn.t3")
}

fn nvidia<L: Lower>(g: &mut L, x: &L::V, m: &Nvidia) -> Result<L::V> {
    let x = g.conv_act(x, &m.c1, "c1")?; // 24 x 45 x 82
    let x = g.conv_act(&x, &m.c2, "c2")?; // 36 x 21 x 39
    let x = g.conv_act(&x, &m.c3, "c3")?; // 48 x 9 x 18
    let x = g.conv_act(&x, &m.c4, "c4")?; // 64 x 4 x 8
    let x = g.conv_act(&x, &m.c5, "c5")?; // 64 x 2 x 6
    let x = g.flatten(&x, "flatten")?; // 768, channel-major
    let x = g.linear_act(&x, &m.fc1, "fc1")?;
    let x = g.linear_act(&x, &m.fc2, "fc2")?;
    let x = g.linear_act(&x, &m.fc3, "fc3")?;
    g.steps(&x)
}
