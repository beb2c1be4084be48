//! The four nets as ONNX graphs: the layer groups of
//! [`crate::models::lower`] as ONNX nodes, plus F-RFCN's recurrent half.
//! Value and weight names are the burn module paths, which are also the
//! PyTorch `state_dict` names (docs/deploy.md).

use anyhow::Result;

use super::graph::{Builder, Value, int};
use crate::models::blocks::{ConvAct, LinearAct, Pool};
use crate::models::fire::Fire;
use crate::models::frfcn::{EMBED, Frfcn, HIDDEN, StepHead};
use crate::models::lower::{self, Lower};
use crate::models::{Act, FRAMES, HEIGHT, Net, STEPS, WIDTH};

impl Lower for Builder {
    type V = Value;

    fn conv_act(&mut self, x: &Value, m: &ConvAct, name: &str) -> Result<Value> {
        let y = self.conv(x, &m.conv, &format!("{name}.conv"))?;
        let y = self.act(&y, m.act, name);
        match &m.bn {
            Some(bn) => self.batch_norm(&y, bn, &format!("{name}.bn")),
            None => Ok(y),
        }
    }

    fn pool(&mut self, x: &Value, p: &Pool, name: &str) -> Result<Value> {
        Ok(self.pool_node(x, p, name))
    }

    fn fire(&mut self, x: &Value, m: &Fire, name: &str) -> Result<Value> {
        let s = self.conv(x, &m.squeeze, &format!("{name}.squeeze"))?;
        let s = self.act(&s, Act::Elu, &format!("{name}.squeeze"));
        let a = self.conv(&s, &m.expand1, &format!("{name}.expand1"))?;
        let a = self.act(&a, Act::Elu, &format!("{name}.expand1"));
        let c = self.conv(&s, &m.expand3, &format!("{name}.expand3"))?;
        let c = self.act(&c, Act::Elu, &format!("{name}.expand3"));
        let cat = self.node("Concat", &format!("{name}.concat"), &[&a, &c], vec![int("axis", 1)]);
        self.batch_norm(&cat, &m.bn, &format!("{name}.bn"))
    }

    fn flatten(&mut self, x: &Value, name: &str) -> Result<Value> {
        Ok(self.node("Flatten", name, &[x], vec![int("axis", 1)]))
    }

    fn linear_act(&mut self, x: &Value, m: &LinearAct, name: &str) -> Result<Value> {
        let y = self.linear(x, &m.linear, &format!("{name}.linear"))?;
        let y = self.act(&y, m.act, name);
        match &m.bn {
            Some(bn) => self.batch_norm(&y, bn, &format!("{name}.bn")),
            None => Ok(y),
        }
    }

    fn steps(&mut self, x: &Value) -> Result<Value> {
        Ok(self.reshape(x, &[-1, STEPS as i64, 2], "steps"))
    }
}

/// `[R, 64]` -> `[R, 2]`.
fn step_head(g: &mut Builder, x: &str, m: &StepHead) -> Result<Value> {
    let x = g.batch_norm(x, &m.bn1, "head.bn1")?;
    let x = g.linear(&x, &m.fc1, "head.fc1")?;
    let x = g.act(&x, Act::Elu, "head.fc1");
    let x = g.batch_norm(&x, &m.bn2, "head.bn2")?;
    let x = g.linear(&x, &m.fc2, "head.fc2")?;
    Ok(g.act(&x, Act::Sigmoid, "head.fc2"))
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

/// The whole net: `frames` `[N, 36, 94, 168]` -> the last value, `[N, 12, 2]`.
pub fn whole(g: &mut Builder, x: &str, net: &Net) -> Result<Value> {
    if let Some(y) = lower::feed_forward(g, &x.to_string(), net)? {
        return Ok(y);
    }
    let Net::Frfcn(m) = net else { unreachable!("only F-RFCN is not feed-forward") };
    let per_frame = g.reshape(x, &[-1, crate::facts::STEREO_CHANNELS as i64, HEIGHT as i64, WIDTH as i64], "frames_per_frame"); // [N*6, 6, 94, 168]
    let e = lower::frame_cnn(g, &per_frame, &m.cnn)?;
    let emb = g.reshape(&e, &[-1, FRAMES as i64, EMBED as i64], "embeddings"); // [N, 6, 32]
    frfcn_predict(g, &emb, m)
}

/// F-RFCN's per-frame half: one stereo frame `[N, 6, 94, 168]` -> `[N, 32]`.
pub fn embed(g: &mut Builder, x: &str, m: &Frfcn) -> Result<Value> {
    let e = lower::frame_cnn(g, &x.to_string(), &m.cnn)?;
    Ok(g.reshape(&e, &[-1, EMBED as i64], "embedding"))
}

/// F-RFCN's recurrent half: `[N, 6, 32]` -> `[N, 12, 2]`.
pub fn head(g: &mut Builder, emb: &str, m: &Frfcn) -> Result<Value> {
    frfcn_predict(g, emb, m)
}
