//! The operations under autodiff: each records one graph node whose
//! backward pass is the matching `*_backward` operation, so burn's
//! autodiff never sees the kernels' internals.

use burn::backend::{AutodiffBackend, Backend};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::tensor::FloatTensor;

use super::DriveOps;

#[derive(Debug)]
struct ConvBackward;

impl<B: Backend + DriveOps> Backward<B, 3> for ConvBackward {
    type State = (NodeId, NodeId, B::FloatTensorPrimitive, usize, usize, u8);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x_state, w_state, y, stride, pad, act) = ops.state;
        let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_state);
        let w = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(w_state);
        let (dx, dw, db) = B::drive_conv2d_backward(x, w, y, dy, stride, pad, act, node_x.is_some());
        if let Some(node) = node_x {
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, dw);
        }
        if let Some(node) = node_b {
            grads.register::<B>(node.id, db);
        }
    }
}

#[derive(Debug)]
struct ConvBnBackward;

impl<B: Backend + DriveOps> Backward<B, 5> for ConvBnBackward {
    type State = ([NodeId; 3], [B::FloatTensorPrimitive; 3], (usize, usize, u8, f64));

    fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let (ids, [z, mean, var], (stride, pad, act, epsilon)) = ops.state;
        let [x, w, gamma] = ids.map(|id| checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(id));
        let need_dx = ops.parents[0].is_some();
        let (dx, dw, db, dgamma, dbeta) = B::drive_conv_bn_backward(x, w, z, gamma, mean, var, dy, stride, pad, act, epsilon, need_dx);
        for (node, g) in ops.parents.into_iter().zip([dx, dw, db, dgamma, dbeta]) {
            if let Some(node) = node {
                grads.register::<B>(node.id, g);
            }
        }
    }
}

/// `(n, h, w, stride, pad, act, in_norm, stats, in_eps)` of a packed convolution.
type PackedArgs = (usize, usize, usize, usize, usize, u8, bool, bool, f64);

#[derive(Debug)]
struct ConvPackedBackward;

impl<B: Backend + DriveOps> Backward<B, 5> for ConvPackedBackward {
    type State = ([NodeId; 4], B::FloatTensorPrimitive, PackedArgs);

    fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dout = grads.consume::<B>(&ops.node);
        let (ids, out, (n, h, w, stride, pad, act, in_norm, stats, in_eps)) = ops.state;
        let [x, in_gamma, in_beta, weight] = ids.map(|id| checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(id));
        let need_dx = ops.parents[0].is_some();
        let (dx, dw, db, dg, dbeta) = B::drive_conv_packed_backward(x, in_gamma, in_beta, weight, out, dout, n, h, w, stride, pad, act, in_norm, stats, in_eps, need_dx);
        for (node, g) in ops.parents.into_iter().zip([dx, dg, dbeta, dw, db]) {
            if let Some(node) = node {
                grads.register::<B>(node.id, g);
            }
        }
    }
}

#[derive(Debug)]
struct BnApplyBackward;

impl<B: Backend + DriveOps> Backward<B, 3> for BnApplyBackward {
    type State = ([NodeId; 2], (usize, usize, usize, f64));

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let (ids, (n, h, w, eps)) = ops.state;
        let [packed, gamma] = ids.map(|id| checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(id));
        let (dp, dg, db) = B::drive_bn_apply_backward(packed, gamma, dy, n, h, w, eps);
        for (node, g) in ops.parents.into_iter().zip([dp, dg, db]) {
            if let Some(node) = node {
                grads.register::<B>(node.id, g);
            }
        }
    }
}

#[derive(Debug)]
struct BatchNormBackward;

impl<B: Backend + DriveOps> Backward<B, 3> for BatchNormBackward {
    type State = (NodeId, NodeId, B::FloatTensorPrimitive, B::FloatTensorPrimitive, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x_state, gamma_state, mean, var, epsilon) = ops.state;
        let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_state);
        let gamma = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(gamma_state);
        let (dx, dgamma, dbeta) = B::drive_batch_norm_backward(x, gamma, mean, var, dy, epsilon);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = node_gamma {
            grads.register::<B>(node.id, dgamma);
        }
        if let Some(node) = node_beta {
            grads.register::<B>(node.id, dbeta);
        }
    }
}

#[derive(Debug)]
struct PoolBackward;

impl<B: Backend + DriveOps> Backward<B, 1> for PoolBackward {
    type State = (NodeId, B::FloatTensorPrimitive, u8, usize, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x_state, y, kind, k, stride) = ops.state;
        if let Some(node) = node_x {
            let x = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(x_state);
            grads.register::<B>(node.id, B::drive_pool2d_backward(x, y, dy, kind, k, stride));
        }
    }
}

#[derive(Debug)]
struct DropoutBackward;

impl<B: Backend + DriveOps> Backward<B, 1> for DropoutBackward {
    type State = (B::FloatTensorPrimitive, f64, u64, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (y, keep, seed, group) = ops.state;
        if let Some(node) = node_x {
            // The same mask, from the same seed (and the output's zeros).
            grads.register::<B>(node.id, B::drive_dropout_backward(y, dy, keep, seed, group));
        }
    }
}

#[derive(Debug)]
struct LstmBackward;

impl<B: Backend + DriveOps> Backward<B, 6> for LstmBackward {
    type State = ([NodeId; 5], B::FloatTensorPrimitive, B::FloatTensorPrimitive);

    fn backward(self, ops: Ops<Self::State, 6>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let dout = grads.consume::<B>(&ops.node);
        let (ids, out, cache) = ops.state;
        let [x, h0, c0, w_ih, w_hh] = ids.map(|id| checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(id));
        let (dx, dh0, dc0, dwi, dwh, db) = B::drive_lstm_backward(x, h0, c0, w_ih, w_hh, out, cache, dout);
        for (node, g) in ops.parents.into_iter().zip([dx, dh0, dc0, dwi, dwh, db]) {
            if let Some(node) = node {
                grads.register::<B>(node.id, g);
            }
        }
    }
}

impl<B: Backend + DriveOps, C: CheckpointStrategy> DriveOps for Autodiff<B, C> {
    fn drive_lstm(
        x: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let wrap = <Autodiff<B, C> as AutodiffBackend>::from_inner;
        match LstmBackward.prepare::<C>([x.node(), h0.node(), c0.node(), w_ih.node(), w_hh.node(), b.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let ids = [prep.checkpoint(&x), prep.checkpoint(&h0), prep.checkpoint(&c0), prep.checkpoint(&w_ih), prep.checkpoint(&w_hh)];
                let (out, cache) = B::drive_lstm(x.into_primitive(), h0.into_primitive(), c0.into_primitive(), w_ih.into_primitive(), w_hh.into_primitive(), b.into_primitive());
                let y = prep.finish((ids, out.clone(), cache.clone()), out);
                (y, wrap(cache))
            }
            OpsKind::UnTracked(prep) => {
                let (out, cache) = B::drive_lstm(x.into_primitive(), h0.into_primitive(), c0.into_primitive(), w_ih.into_primitive(), w_hh.into_primitive(), b.into_primitive());
                (prep.finish(out), wrap(cache))
            }
        }
    }

    fn drive_lstm_backward(
        _x: FloatTensor<Self>,
        _h0: FloatTensor<Self>,
        _c0: FloatTensor<Self>,
        _w_ih: FloatTensor<Self>,
        _w_hh: FloatTensor<Self>,
        _out: FloatTensor<Self>,
        _cache: FloatTensor<Self>,
        _dout: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        unreachable!("drive's LSTM has no second derivative; only its own backward pass calls this, below autodiff")
    }

    fn drive_pool2d(x: FloatTensor<Self>, kind: u8, k: usize, stride: usize) -> FloatTensor<Self> {
        match PoolBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let y = B::drive_pool2d(x.into_primitive(), kind, k, stride);
                prep.finish((x_state, y.clone(), kind, k, stride), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::drive_pool2d(x.into_primitive(), kind, k, stride)),
        }
    }

    fn drive_pool2d_backward(
        _x: FloatTensor<Self>,
        _y: FloatTensor<Self>,
        _dy: FloatTensor<Self>,
        _kind: u8,
        _k: usize,
        _stride: usize,
    ) -> FloatTensor<Self> {
        unreachable!("drive's pooling has no second derivative; only its own backward pass calls this, below autodiff")
    }

    fn drive_dropout(x: FloatTensor<Self>, keep: f64, seed: u64, group: usize) -> FloatTensor<Self> {
        match DropoutBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = B::drive_dropout(x.into_primitive(), keep, seed, group);
                prep.finish((y.clone(), keep, seed, group), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::drive_dropout(x.into_primitive(), keep, seed, group)),
        }
    }

    fn drive_dropout_backward(_y: FloatTensor<Self>, _dy: FloatTensor<Self>, _keep: f64, _seed: u64, _group: usize) -> FloatTensor<Self> {
        unreachable!("drive's dropout has no second derivative; only its own backward pass calls this, below autodiff")
    }

    fn drive_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>, stride: usize, pad: usize, act: u8) -> FloatTensor<Self> {
        match ConvBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let w_state = prep.checkpoint(&weight);
                let y = B::drive_conv2d(x.into_primitive(), weight.into_primitive(), bias.into_primitive(), stride, pad, act);
                prep.finish((x_state, w_state, y.clone(), stride, pad, act), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::drive_conv2d(x.into_primitive(), weight.into_primitive(), bias.into_primitive(), stride, pad, act))
            }
        }
    }

    fn drive_conv2d_backward(
        _x: FloatTensor<Self>,
        _weight: FloatTensor<Self>,
        _y: FloatTensor<Self>,
        _dy: FloatTensor<Self>,
        _stride: usize,
        _pad: usize,
        _act: u8,
        _need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        unreachable!("drive's convolution has no second derivative; only its own backward pass calls this, below autodiff")
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_bn(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        act: u8,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let wrap = <Autodiff<B, C> as AutodiffBackend>::from_inner;
        let nodes = [x.node(), weight.node(), bias.node(), gamma.node(), beta.node()];
        let run = |x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>| {
            B::drive_conv_bn(x.into_primitive(), weight.into_primitive(), bias.into_primitive(), gamma.into_primitive(), beta.into_primitive(), stride, pad, act, epsilon)
        };
        match ConvBnBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let ids = [prep.checkpoint(&x), prep.checkpoint(&weight), prep.checkpoint(&gamma)];
                let (y, z, mean, var) = run(x, weight, bias, gamma, beta);
                let y = prep.finish((ids, [z.clone(), mean.clone(), var.clone()], (stride, pad, act, epsilon)), y);
                (y, wrap(z), wrap(mean), wrap(var))
            }
            OpsKind::UnTracked(prep) => {
                let (y, z, mean, var) = run(x, weight, bias, gamma, beta);
                (prep.finish(y), wrap(z), wrap(mean), wrap(var))
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_bn_backward(
        _x: FloatTensor<Self>,
        _weight: FloatTensor<Self>,
        _z: FloatTensor<Self>,
        _gamma: FloatTensor<Self>,
        _mean: FloatTensor<Self>,
        _variance: FloatTensor<Self>,
        _dy: FloatTensor<Self>,
        _stride: usize,
        _pad: usize,
        _act: u8,
        _epsilon: f64,
        _need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        unreachable!("drive's convolution + BatchNorm has no second derivative; only its own backward pass calls this, below autodiff")
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_packed(
        x: FloatTensor<Self>,
        in_gamma: FloatTensor<Self>,
        in_beta: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        n: usize,
        h: usize,
        w: usize,
        stride: usize,
        pad: usize,
        act: u8,
        in_norm: bool,
        stats: bool,
        in_eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let wrap = <Autodiff<B, C> as AutodiffBackend>::from_inner;
        let nodes = [x.node(), in_gamma.node(), in_beta.node(), weight.node(), bias.node()];
        let args = (n, h, w, stride, pad, act, in_norm, stats, in_eps);
        let run = |x: FloatTensor<Self>, g: FloatTensor<Self>, b: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>| {
            B::drive_conv_packed(x.into_primitive(), g.into_primitive(), b.into_primitive(), weight.into_primitive(), bias.into_primitive(), n, h, w, stride, pad, act, in_norm, stats, in_eps)
        };
        match ConvPackedBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let ids = [prep.checkpoint(&x), prep.checkpoint(&in_gamma), prep.checkpoint(&in_beta), prep.checkpoint(&weight)];
                let (out, mean, var) = run(x, in_gamma, in_beta, weight, bias);
                let out = prep.finish((ids, out.clone(), args), out);
                (out, wrap(mean), wrap(var))
            }
            OpsKind::UnTracked(prep) => {
                let (out, mean, var) = run(x, in_gamma, in_beta, weight, bias);
                (prep.finish(out), wrap(mean), wrap(var))
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_packed_backward(
        _x: FloatTensor<Self>,
        _in_gamma: FloatTensor<Self>,
        _in_beta: FloatTensor<Self>,
        _weight: FloatTensor<Self>,
        _out: FloatTensor<Self>,
        _dout: FloatTensor<Self>,
        _n: usize,
        _h: usize,
        _w: usize,
        _stride: usize,
        _pad: usize,
        _act: u8,
        _in_norm: bool,
        _stats: bool,
        _in_eps: f64,
        _need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        unreachable!("drive's packed convolution has no second derivative; only its own backward pass calls this, below autodiff")
    }

    fn drive_bn_apply(packed: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, n: usize, h: usize, w: usize, eps: f64) -> FloatTensor<Self> {
        match BnApplyBackward.prepare::<C>([packed.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let ids = [prep.checkpoint(&packed), prep.checkpoint(&gamma)];
                let y = B::drive_bn_apply(packed.into_primitive(), gamma.into_primitive(), beta.into_primitive(), n, h, w, eps);
                prep.finish((ids, (n, h, w, eps)), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::drive_bn_apply(packed.into_primitive(), gamma.into_primitive(), beta.into_primitive(), n, h, w, eps)),
        }
    }

    fn drive_bn_apply_backward(
        _packed: FloatTensor<Self>,
        _gamma: FloatTensor<Self>,
        _dy: FloatTensor<Self>,
        _n: usize,
        _h: usize,
        _w: usize,
        _eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        unreachable!("drive's BatchNorm has no second derivative; only its own backward pass calls this, below autodiff")
    }

    fn drive_batch_norm(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, epsilon: f64) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let wrap = <Autodiff<B, C> as AutodiffBackend>::from_inner;
        match BatchNormBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let g_state = prep.checkpoint(&gamma);
                let (y, mean, var) = B::drive_batch_norm(x.into_primitive(), gamma.into_primitive(), beta.into_primitive(), epsilon);
                let y = prep.finish((x_state, g_state, mean.clone(), var.clone(), epsilon), y);
                (y, wrap(mean), wrap(var))
            }
            OpsKind::UnTracked(prep) => {
                let (y, mean, var) = B::drive_batch_norm(x.into_primitive(), gamma.into_primitive(), beta.into_primitive(), epsilon);
                (prep.finish(y), wrap(mean), wrap(var))
            }
        }
    }

    fn drive_batch_norm_backward(
        _x: FloatTensor<Self>,
        _gamma: FloatTensor<Self>,
        _mean: FloatTensor<Self>,
        _variance: FloatTensor<Self>,
        _dy: FloatTensor<Self>,
        _epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        unreachable!("drive's BatchNorm has no second derivative; only its own backward pass calls this, below autodiff")
    }
}
