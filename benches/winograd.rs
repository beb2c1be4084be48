//! Training's 3x3 stride-1 convolution kernels on one thread: the direct
//! kernel against Winograd F(2x2, 3x3) and F(4x4, 3x3), per image, on the
//! layer shapes where they differ most (F-RFCN's per-frame CNN at 94x168,
//! its first 6-channel layer, and a Fire expand at 23x41). Training takes
//! F(2x2, 3x3) where `kernels::winograd::wins` says
//! (docs/speed.md). `cargo bench --bench winograd`.

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use drive::kernels::conv::{tile_shapes_for_lanes, untimed_blocks};
use drive::kernels::conv_grad::ConvWeightGrad;
use drive::kernels::winograd::{self, Tiling, WinoConv};
use drive::kernels::{Act, ConvIo, ConvShape, Isa, Layout, PackedConv};

fn kernels(c: &mut Criterion) {
    let isa = Isa::detected();
    let lanes = isa.lanes();
    let mut g = c.benchmark_group("conv3x3_1thread");
    g.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    // (name, cin, cout, h, w, input with a pixel's channels together as training's forward pass has it)
    let layers = [
        ("frfcn_12to16_94x168_forward", 12, 16, 94, 168, true),
        ("frfcn_16to12_94x168_input_grad", 16, 12, 94, 168, false),
        ("frfcn_6to12_94x168_forward", 6, 12, 94, 168, true),
        ("fire_16to16_23x41_forward", 16, 16, 23, 41, true),
    ];
    for (name, cin, cout, h, w, together) in layers {
        let s = ConvShape { cin, cout, kh: 3, kw: 3, stride: 1, pad: 1 };
        let xl = if together { Layout::blocked(cin, cin, h, w, 1) } else { Layout::blocked(cin, lanes, h, w, 1) };
        let wt: Vec<f32> = (0..cout * cin * 9).map(|i| ((i * 7919) % 1013) as f32 / 1013.0 - 0.5).collect();
        let bias = vec![0.1f32; cout];
        let xb: Vec<f32> = (0..xl.len()).map(|i| ((i * 104729) % 997) as f32 / 997.0).collect();
        let nb = untimed_blocks(lanes, cout.div_ceil(lanes));
        let tile = *tile_shapes_for_lanes(lanes).iter().rfind(|t| t.0 == nb).expect("tile");
        let direct = PackedConv::new(s, &wt, Some(&bias), Act::Elu, None, &xl, lanes, tile);
        let yl = direct.out_layout(h, w, 0);
        let mut yb = vec![0f32; yl.len()];
        let io = ConvIo::new(&s, &xb, &xl, &mut yb, &yl, 0);
        g.bench_function(format!("{name}_direct"), |b| b.iter(|| unsafe { direct.run(isa, &io, 0..direct.items(h)) }));
        for tiling in [Tiling::F2, Tiling::F4] {
            let wc = WinoConv::new(tiling, s, &wt, Some(&bias), Act::Elu, None, &xl, lanes, winograd::default_tile(lanes, direct.out_blocks), direct.out_blocks);
            g.bench_function(format!("{name}_{tiling:?}"), |b| b.iter(|| unsafe { wc.run(isa, &io, 0..wc.items(h, w)) }));
        }
    }
    // Weight gradients: the direct kernel (input with a pixel's channels
    // together, gradient plain) against F(2x2, 3x3) (both blocked).
    for (name, cin, cout, h, w) in [("frfcn_12to16_94x168_weight_grad", 12, 16, 94, 168), ("frfcn_6to12_94x168_weight_grad", 6, 12, 94, 168), ("fire_16to16_23x41_weight_grad", 16, 16, 23, 41)] {
        let s = ConvShape { cin, cout, kh: 3, kw: 3, stride: 1, pad: 1 };
        let val = |i: usize| ((i * 104729) % 997) as f32 / 997.0 - 0.5;
        let dz: Vec<f32> = (0..cout * h * w).map(val).collect();
        let x: Vec<f32> = (0..cin * h * w).map(|i| val(i + 7)).collect();
        let zl = Layout::blocked(cout, lanes, h, w, 1);
        let mut zb = vec![0f32; zl.len()];
        zl.from_nchw(&dz, &mut zb);
        let mut db = vec![0f32; cout];
        let direct_xl = Layout::blocked(cin, cin, h, w, 1);
        for (kind, wino) in [("direct", false), ("F2", true)] {
            let wg = ConvWeightGrad::new(isa, &s, h, w, &zl, &direct_xl, wino);
            let xl = wg.input_layout();
            let mut xb = vec![0f32; xl.len()];
            xl.from_nchw(&x, &mut xb);
            let mut totals = vec![0f32; wg.scratch_len()];
            g.bench_function(format!("{name}_{kind}"), |b| b.iter(|| unsafe { wg.add_image(&xb, &zb, &dz, &mut db, &mut totals) }));
        }
    }
    g.finish();
}

criterion_group!(benches, kernels);
criterion_main!(benches);
