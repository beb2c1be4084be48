//! A small ONNX graph builder over burn modules. Each layer helper writes
//! the ONNX nodes and initializers for one burn layer and, from the same
//! weights, the entries of the PyTorch `state_dict` that layer would have,
//! so the ONNX file and the safetensors file cannot disagree about which
//! weight is which.

use anyhow::{Result, bail};
use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, Linear, Lstm, PaddingConfig2d};
use burn::tensor::Tensor;

use super::onnx_proto::{
    AttributeProto, Dimension, GraphProto, NodeProto, TensorProto, TensorShapeProto, TensorTypeProto, TypeProto,
    ValueInfoProto, attr_type, data_type,
};
use crate::models::Act;
use crate::models::blocks::Pool;

/// A weight as PyTorch holds it: its `state_dict` name, shape and values.
#[derive(Clone, Debug, PartialEq)]
pub struct TorchTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: TorchData,
}

#[derive(Clone, Debug, PartialEq)]
pub enum TorchData {
    F32(Vec<f32>),
    /// BatchNorm's `num_batches_tracked`, which PyTorch's strict `load_state_dict` expects.
    I64(Vec<i64>),
}

/// One value of the graph, by name. Graph inputs, node outputs and
/// initializers all live in one namespace.
pub type Value = String;

#[derive(Default)]
pub struct Builder {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    torch: Vec<TorchTensor>,
    used: std::collections::HashSet<String>,
}

/// The values of one tensor, read back from the device.
fn values<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading a weight: {e:?}"))
}

fn transpose(data: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0f32; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = data[r * cols + c];
        }
    }
    out
}

pub fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto { name: Some(name.into()), ints: v.to_vec(), r#type: Some(attr_type::INTS), ..Default::default() }
}

pub fn int(name: &str, v: i64) -> AttributeProto {
    AttributeProto { name: Some(name.into()), i: Some(v), r#type: Some(attr_type::INT), ..Default::default() }
}

pub fn float(name: &str, v: f32) -> AttributeProto {
    AttributeProto { name: Some(name.into()), f: Some(v), r#type: Some(attr_type::FLOAT), ..Default::default() }
}

fn tensor_attr(name: &str, t: TensorProto) -> AttributeProto {
    AttributeProto { name: Some(name.into()), t: Some(t), r#type: Some(attr_type::TENSOR), ..Default::default() }
}

fn f32_tensor(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: Some(data_type::FLOAT),
        name: Some(name.into()),
        raw_data: Some(data.iter().flat_map(|v| v.to_le_bytes()).collect()),
    }
}

fn i64_tensor(name: &str, dims: &[usize], data: &[i64]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: Some(data_type::INT64),
        name: Some(name.into()),
        raw_data: Some(data.iter().flat_map(|v| v.to_le_bytes()).collect()),
    }
}

/// A float32 graph input or output; `None` dims are the dynamic batch `N`.
pub fn value_info(name: &str, dims: &[Option<usize>]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| match d {
            Some(v) => Dimension { dim_value: Some(*v as i64), dim_param: None },
            None => Dimension { dim_value: None, dim_param: Some("N".into()) },
        })
        .collect();
    ValueInfoProto {
        name: Some(name.into()),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto { elem_type: Some(data_type::FLOAT), shape: Some(TensorShapeProto { dim }) }),
        }),
    }
}

impl Builder {
    /// A builder whose graph reads `input` and writes `output`: both names
    /// are claimed up front, so no node output takes them.
    pub fn new(input: &str, output: &str) -> (Self, Value) {
        let mut b = Self::default();
        b.used.insert(output.to_string());
        let x = b.fresh(input);
        (b, x)
    }

    /// A fresh value name derived from `base`.
    fn fresh(&mut self, base: &str) -> Value {
        let mut name = base.to_string();
        let mut k = 1;
        while !self.used.insert(name.clone()) {
            k += 1;
            name = format!("{base}_{k}");
        }
        name
    }

    /// Appends a node with one output named after `name` and returns that output.
    pub fn node(&mut self, op: &str, name: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> Value {
        let out = self.fresh(name);
        self.node_n(op, &out, inputs, std::slice::from_ref(&out), attrs);
        out
    }

    fn node_n(&mut self, op: &str, name: &str, inputs: &[&str], outputs: &[Value], attrs: Vec<AttributeProto>) {
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outputs.to_vec(),
            name: Some(name.into()),
            op_type: Some(op.into()),
            attribute: attrs,
        });
    }

    /// A float32 initializer (a weight or constant), optionally also a PyTorch tensor.
    fn init(&mut self, name: &str, dims: &[usize], data: &[f32]) -> Value {
        let name = self.fresh(name);
        self.inits.push(f32_tensor(&name, dims, data));
        name
    }

    pub fn const_i64(&mut self, name: &str, data: &[i64]) -> Value {
        let name = self.fresh(name);
        self.inits.push(i64_tensor(&name, &[data.len()], data));
        name
    }

    fn torch(&mut self, name: String, shape: &[usize], data: TorchData) {
        self.torch.push(TorchTensor { name, shape: shape.to_vec(), data });
    }

    /// `Conv` with the module's kernel, stride, padding and bias.
    pub fn conv(&mut self, x: &str, conv: &Conv2d, prefix: &str) -> Result<Value> {
        let w = conv.weight.val();
        let dims = w.dims();
        let w = values(w)?;
        let pads = match conv.padding {
            PaddingConfig2d::Explicit(top, left, bottom, right) => [top, left, bottom, right],
            PaddingConfig2d::Valid => [0; 4],
            PaddingConfig2d::Same => bail!("{prefix}: 'same' padding is not exported"),
        };
        let (wn, wname) = (format!("{prefix}.weight"), self.init(&format!("{prefix}.weight"), &dims, &w));
        self.torch(wn, &dims, TorchData::F32(w));
        let mut inputs = vec![x.to_string(), wname];
        if let Some(b) = &conv.bias {
            let b = values(b.val())?;
            inputs.push(self.init(&format!("{prefix}.bias"), &[b.len()], &b));
            self.torch(format!("{prefix}.bias"), &[b.len()], TorchData::F32(b));
        }
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let attrs = vec![
            ints("kernel_shape", &[dims[2] as i64, dims[3] as i64]),
            ints("strides", &conv.stride.map(|s| s as i64)),
            // ONNX orders pads as all begins, then all ends: [top, left, bottom, right].
            ints("pads", &pads.map(|p| p as i64)),
            ints("dilations", &conv.dilation.map(|d| d as i64)),
            int("group", conv.groups as i64),
        ];
        Ok(self.node("Conv", prefix, &inputs, attrs))
    }

    /// `BatchNormalization` in inference form (running statistics). Works on
    /// `[N, C, H, W]` and on `[N, C]`.
    pub fn batch_norm(&mut self, x: &str, bn: &BatchNorm, prefix: &str) -> Result<Value> {
        let gamma = values(bn.gamma.val())?;
        let beta = values(bn.beta.val())?;
        let mean = values(bn.running_mean.value())?;
        let var = values(bn.running_var.value())?;
        let c = gamma.len();
        let mut inputs = vec![x.to_string()];
        for (leaf, data) in [("weight", gamma), ("bias", beta), ("running_mean", mean), ("running_var", var)] {
            let name = format!("{prefix}.{leaf}");
            inputs.push(self.init(&name, &[c], &data));
            self.torch(name, &[c], TorchData::F32(data));
        }
        self.torch(format!("{prefix}.num_batches_tracked"), &[], TorchData::I64(vec![0]));
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        Ok(self.node("BatchNormalization", prefix, &inputs, vec![float("epsilon", bn.epsilon as f32)]))
    }

    pub fn act(&mut self, x: &str, act: Act, prefix: &str) -> Value {
        match act {
            Act::Relu => self.node("Relu", &format!("{prefix}.relu"), &[x], vec![]),
            Act::Elu => self.node("Elu", &format!("{prefix}.elu"), &[x], vec![float("alpha", 1.0)]),
            Act::Sigmoid => self.node("Sigmoid", &format!("{prefix}.sigmoid"), &[x], vec![]),
        }
    }

    /// The spec's pool: 3x3, stride 2, no padding, ceil mode. Average pooling
    /// divides by the window's cells inside the input, as burn does.
    pub fn pool_node(&mut self, x: &str, pool: &Pool, name: &str) -> Value {
        let (op, kernel, stride, ceil, extra) = match pool {
            Pool::Max(p) => ("MaxPool", p.kernel_size, p.stride, p.ceil_mode, vec![]),
            Pool::Avg(p) => ("AveragePool", p.kernel_size, p.stride, p.ceil_mode, vec![int("count_include_pad", 0)]),
        };
        let mut attrs = vec![
            ints("kernel_shape", &kernel.map(|k| k as i64)),
            ints("strides", &stride.map(|s| s as i64)),
            ints("pads", &[0, 0, 0, 0]),
            int("ceil_mode", ceil as i64),
        ];
        attrs.extend(extra);
        self.node(op, name, &[x], attrs)
    }

    /// `Gemm` with PyTorch's `[out, in]` weight (`transB = 1`); burn keeps `[in, out]`.
    pub fn linear(&mut self, x: &str, lin: &Linear, prefix: &str) -> Result<Value> {
        let w = lin.weight.val();
        let [din, dout] = w.dims();
        let w = transpose(&values(w)?, din, dout);
        let mut inputs = vec![x.to_string(), self.init(&format!("{prefix}.weight"), &[dout, din], &w)];
        self.torch(format!("{prefix}.weight"), &[dout, din], TorchData::F32(w));
        if let Some(b) = &lin.bias {
            let b = values(b.val())?;
            inputs.push(self.init(&format!("{prefix}.bias"), &[dout], &b));
            self.torch(format!("{prefix}.bias"), &[dout], TorchData::F32(b));
        }
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        Ok(self.node("Gemm", prefix, &inputs, vec![int("transB", 1)]))
    }

    /// One ONNX `LSTM` over `x` (`[seq, N, in]`), from `(h0, c0)` (`[1, N, H]`)
    /// or zeros. Returns `(Y [seq, 1, N, H], Y_h, Y_c)`.
    ///
    /// burn keeps a gate controller per gate (input Linear + hidden Linear,
    /// each with a bias). ONNX stacks the gates as i, o, f, c with both bias
    /// vectors in `B`; PyTorch stacks them as i, f, g (= c), o.
    pub fn lstm(&mut self, x: &str, state: Option<(&str, &str)>, lstm: &Lstm, prefix: &str) -> Result<(Value, Value, Value)> {
        let forget = lstm.forget_gate.as_ref().ok_or_else(|| anyhow::anyhow!("{prefix}: coupled-gate LSTMs are not exported"))?;
        if lstm.clip.is_some() || lstm.reverse {
            bail!("{prefix}: LSTMs with clipping or reversed input are not exported");
        }
        let gate = |g: &burn::nn::GateController| -> Result<[Vec<f32>; 4]> {
            let (wi, wh) = (g.input_transform.weight.val(), g.hidden_transform.weight.val());
            let ([din, h], [hh, _]) = (wi.dims(), wh.dims());
            let bias = |l: &Linear| -> Result<Vec<f32>> {
                match &l.bias {
                    Some(b) => values(b.val()),
                    None => Ok(vec![0.0; h]),
                }
            };
            // [H, in] and [H, H]: one output row per hidden unit.
            Ok([transpose(&values(wi)?, din, h), transpose(&values(wh)?, hh, h), bias(&g.input_transform)?, bias(&g.hidden_transform)?])
        };
        let (i, f, o, c) = (gate(&lstm.input_gate)?, gate(forget)?, gate(&lstm.output_gate)?, gate(&lstm.cell_gate)?);
        let hidden = i[2].len();
        let din = i[0].len() / hidden;
        let stack = |part: usize, order: [&[Vec<f32>; 4]; 4]| -> Vec<f32> { order.iter().flat_map(|g| g[part].iter().copied()).collect() };
        let onnx = [&i, &o, &f, &c];
        let torch = [&i, &f, &c, &o];
        let w = self.init(&format!("{prefix}.W"), &[1, 4 * hidden, din], &stack(0, onnx));
        let r = self.init(&format!("{prefix}.R"), &[1, 4 * hidden, hidden], &stack(1, onnx));
        let b: Vec<f32> = stack(2, onnx).into_iter().chain(stack(3, onnx)).collect();
        let b = self.init(&format!("{prefix}.B"), &[1, 8 * hidden], &b);
        self.torch(format!("{prefix}.weight_ih_l0"), &[4 * hidden, din], TorchData::F32(stack(0, torch)));
        self.torch(format!("{prefix}.weight_hh_l0"), &[4 * hidden, hidden], TorchData::F32(stack(1, torch)));
        self.torch(format!("{prefix}.bias_ih_l0"), &[4 * hidden], TorchData::F32(stack(2, torch)));
        self.torch(format!("{prefix}.bias_hh_l0"), &[4 * hidden], TorchData::F32(stack(3, torch)));
        let (y, yh, yc) = (self.fresh(&format!("{prefix}.Y")), self.fresh(&format!("{prefix}.Y_h")), self.fresh(&format!("{prefix}.Y_c")));
        let (h0, c0) = state.unwrap_or(("", ""));
        let inputs: Vec<&str> =
            if state.is_some() { vec![x, &w, &r, &b, "", h0, c0] } else { vec![x, &w, &r, &b] };
        self.node_n("LSTM", prefix, &inputs, &[y.clone(), yh.clone(), yc.clone()], vec![int("hidden_size", hidden as i64)]);
        Ok((y, yh, yc))
    }

    pub fn reshape(&mut self, x: &str, shape: &[i64], name: &str) -> Value {
        let s = self.const_i64(&format!("{name}.shape"), shape);
        self.node("Reshape", name, &[x, &s], vec![])
    }

    pub fn transpose(&mut self, x: &str, perm: &[i64], name: &str) -> Value {
        self.node("Transpose", name, &[x], vec![ints("perm", perm)])
    }

    /// Zeros of shape `[lead, N, last]`, with N the batch of `like` (`[_, N, _]`).
    pub fn zeros_like_batch(&mut self, like: &str, lead: i64, last: i64, name: &str) -> Value {
        let shape = self.node("Shape", &format!("{name}.batch_shape"), &[like], vec![]);
        let one = self.const_i64(&format!("{name}.batch_axis"), &[1]);
        let n = self.node("Gather", &format!("{name}.batch"), &[&shape, &one], vec![int("axis", 0)]);
        let (l, r) = (self.const_i64(&format!("{name}.lead"), &[lead]), self.const_i64(&format!("{name}.last"), &[last]));
        let dims = self.node("Concat", &format!("{name}.dims"), &[&l, &n, &r], vec![int("axis", 0)]);
        let zero = f32_tensor("value", &[1], &[0.0]);
        self.node("ConstantOfShape", name, &[&dims], vec![tensor_attr("value", zero)])
    }

    /// Finishes the graph with its one input and one output.
    pub fn finish(self, name: &str, input: ValueInfoProto, output: ValueInfoProto, last: &str) -> (GraphProto, Vec<TorchTensor>) {
        let mut nodes = self.nodes;
        let out_name = output.name.clone().unwrap_or_default();
        // Rename the last value to the output's name by an Identity, so every
        // internal name stays descriptive.
        nodes.push(NodeProto {
            input: vec![last.to_string()],
            output: vec![out_name.clone()],
            name: Some(format!("{out_name}.identity")),
            op_type: Some("Identity".into()),
            attribute: vec![],
        });
        let g = GraphProto {
            node: nodes,
            name: Some(name.into()),
            initializer: self.inits,
            doc_string: None,
            input: vec![input],
            output: vec![output],
        };
        (g, self.torch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_swaps_rows_and_columns() {
        // [[1, 2, 3], [4, 5, 6]] -> [[1, 4], [2, 5], [3, 6]]
        assert_eq!(transpose(&[1., 2., 3., 4., 5., 6.], 2, 3), vec![1., 4., 2., 5., 3., 6.]);
    }

    #[test]
    fn names_stay_unique() {
        let (mut b, _) = Builder::new("in", "out");
        let a = b.node("Relu", "x", &["in"], vec![]);
        let c = b.node("Relu", "x", &[&a], vec![]);
        assert_eq!((a.as_str(), c.as_str()), ("x", "x_2"));
    }
}
