#!/usr/bin/env python3
"""drive beside ONNX Runtime and PyTorch (eager and torch.compile) on the same four nets.

Usage (benches/peers/run.sh calls it): peers.py --dir DIR --drive BIN [--threads 2] [--rounds 3] [--no-torch] [--no-compile] [--scaling]

DIR holds what run.sh made: NET.onnx (and frfcn.embed/head.onnx) and
NET.safetensors from `drive export`. This script times, net by net and in
--rounds alternating rounds (so a slow minute of a shared machine hits all
of them alike), `drive bench` (batch-1 inference; with torch also `drive
bench --train`), ONNX Runtime on drive's own ONNX files, and PyTorch eager
on torch_nets.py loaded from drive's safetensors (after checking its outputs
against ONNX Runtime's), all at --threads. It prints one table of ratios
(drive / peer: above 1 means drive is faster) and writes DIR/peers.json.
Each figure is the median over rounds of per-round medians.

Each peer runs in its strongest configuration, and the faster one counts:
- ONNX Runtime on drive's dynamic-batch graph, on the same graph with its
  batch fixed to 1 (a free-dimension override, which lets ORT plan static
  shapes), and on a static batch-1 graph exported by torch.onnx from
  torch_nets.py (a second, independent exporter), all at ORT_ENABLE_ALL.
- PyTorch training eager and under torch.compile (inductor, the default
  mode); the compile time is reported apart and not counted in the rate.
  Compiled steps are cached per net across rounds, so each net compiles once.
--scaling also times `drive bench` at one thread in every round, for the
parallel efficiency (rate at --threads / (--threads x rate at 1)).
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np
import onnxruntime as ort

NETS = ["fcn", "squeezefcn", "frfcn", "nvidia"]
SHAPE = (36, 94, 168)


def median_rate(fn, iters, warmup, per_call=1.0):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(iters):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return per_call / statistics.median(times)


def ort_session(path, threads, batch1=False):
    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if batch1:
        o.add_free_dimension_override_by_name("N", 1)
    return ort.InferenceSession(path, sess_options=o, providers=["CPUExecutionProvider"])


def ort_net(d, n, threads, iters):
    rng = np.random.default_rng(1)
    x = (rng.random((1,) + SHAPE, dtype=np.float32) - 0.5)
    s = ort_session(os.path.join(d, f"{n}.onnx"), threads)
    b1 = ort_session(os.path.join(d, f"{n}.onnx"), threads, batch1=True)
    r = {"fps_dynamic": median_rate(lambda: s.run(None, {"frames": x}), iters, 10),
         "fps_batch1": median_rate(lambda: b1.run(None, {"frames": x}), iters, 10)}
    static = os.path.join(d, f"{n}.torch-static.onnx")
    if os.path.exists(static):
        st = ort_session(static, threads)
        name = st.get_inputs()[0].name
        r["fps_torch_static"] = median_rate(lambda: st.run(None, {name: x}), iters, 10)
    best = max((k for k in r if k.startswith("fps_")), key=lambda k: r[k])
    r["fps"], r["best"] = r[best], best[4:]
    if n == "frfcn":
        e = ort_session(os.path.join(d, "frfcn.embed.onnx"), threads)
        h = ort_session(os.path.join(d, "frfcn.head.onnx"), threads)
        emb = rng.random((1, 6, 32), dtype=np.float32)
        frame = np.ascontiguousarray(x[:, :6])

        def step():
            e.run(None, {"frame": frame})
            h.run(None, {"embeddings": emb})

        r["streaming_fps"] = median_rate(step, iters, 10)
    return r


# Per net: (net, optimiser, compiled step, compile seconds), kept across rounds.
_COMPILED = {}


def torch_export_static(d, n):
    """A static batch-1 ONNX graph of torch_nets.py's net, by torch.onnx (TorchScript exporter)."""
    import torch
    import torch_nets

    net = torch_nets.load(n, os.path.join(d, f"{n}.safetensors")).eval()
    x = torch.rand(1, *SHAPE) - 0.5
    path = os.path.join(d, f"{n}.torch-static.onnx")
    try:
        torch.onnx.export(net, (x,), path, input_names=["frames"], output_names=["commands"], opset_version=17, dynamo=False)
    except Exception as e:  # an exporter that cannot take this net: ORT keeps drive's graphs
        print(f"  {n}: torch.onnx.export failed ({type(e).__name__}: {e}); ORT runs drive's graphs only", file=sys.stderr)
        if os.path.exists(path):
            os.remove(path)


def torch_net(d, n, threads, iters, train_iters, compile_train=True):
    import torch
    import torch.nn.functional as F
    import torch_nets

    torch.set_num_threads(threads)
    torch.manual_seed(1)
    rng = np.random.default_rng(2)
    net = torch_nets.load(n, os.path.join(d, f"{n}.safetensors")).eval()
    s = ort_session(os.path.join(d, f"{n}.onnx"), threads)
    x4 = (rng.random((4,) + SHAPE, dtype=np.float32) - 0.5)
    with torch.inference_mode():
        diff = float(np.abs(net(torch.from_numpy(x4)).numpy() - s.run(None, {"frames": x4})[0]).max())
        x = torch.from_numpy(x4[:1].copy())
        r = {"max_abs_diff_vs_onnx": diff, "fps": median_rate(lambda: net(x), iters, 10)}
        if n == "frfcn":
            frame = x[:, :6].contiguous()
            emb = torch.rand(1, 6, 32)
            r["streaming_fps"] = median_rate(lambda: (net.cnn(frame), net.predict(emb)), iters, 10)
    # Training: Adam as the paper (lr 1e-3, eps 1e-8), MSE, batch 32, train mode.
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
    xb = torch.rand(32, *SHAPE) - 0.5
    yb = torch.rand(32, 12, 2)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = F.mse_loss(net(xb), yb)
        loss.backward()
        opt.step()

    if train_iters:
        r["train_samples_per_s_eager"] = median_rate(step, train_iters, 2, per_call=32.0)
        r["train_samples_per_s"] = r["train_samples_per_s_eager"]
        r["train_best"] = "eager"
    if train_iters and compile_train:
        if n not in _COMPILED:
            cnet = torch_nets.load(n, os.path.join(d, f"{n}.safetensors")).train()
            copt = torch.optim.Adam(cnet.parameters(), lr=1e-3, betas=(0.9, 0.999), eps=1e-8)
            fwd = torch.compile(cnet)

            def cstep():
                copt.zero_grad(set_to_none=True)
                loss = F.mse_loss(fwd(xb), yb)
                loss.backward()
                copt.step()

            t = time.perf_counter()
            cstep()  # compiles forward and backward
            _COMPILED[n] = (cstep, time.perf_counter() - t)
        cstep, compile_s = _COMPILED[n]
        r["compile_s"] = compile_s
        r["train_samples_per_s_compiled"] = median_rate(cstep, train_iters, 2, per_call=32.0)
        if r["train_samples_per_s_compiled"] > r["train_samples_per_s"]:
            r["train_samples_per_s"] = r["train_samples_per_s_compiled"]
            r["train_best"] = "compiled"
    return r, torch.__version__


def drive_net(drive, n, threads, iters, train_iters, train):
    def bench(*extra):
        out = subprocess.run([drive, "--threads", str(threads), "bench", "--model", n, "--json", *extra],
                             check=True, capture_output=True, text=True).stdout
        return json.loads(out)

    r = bench("--iters", str(iters), "--warmup", "10")
    res = {"fps": r["fps"], "streaming_fps": r.get("streaming_fps"), "engine": r.get("engine"), "isa": r.get("isa")}
    if train:
        t = bench("--train", "--iters", str(train_iters), "--warmup", "2")
        res["train_samples_per_s"] = t["samples_per_s"]
        res["train_peak_rss_mb"] = t.get("peak_rss_mb")
    return res


def med(rounds, key):
    vals = [r[key] for r in rounds if r.get(key) is not None]
    return statistics.median(vals) if vals else None


def ratio(a, b):
    return None if a is None or b is None else a / b


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", required=True)
    ap.add_argument("--drive", required=True, help="the drive binary")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--train-iters", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--nets", default=",".join(NETS), help="comma-separated subset of " + ",".join(NETS))
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--no-compile", action="store_true", help="PyTorch training eager only")
    ap.add_argument("--scaling", action="store_true", help="also drive at one thread, for the parallel efficiency")
    a = ap.parse_args()
    nets = [n for n in a.nets.split(",") if n]
    unknown = [n for n in nets if n not in NETS]
    if unknown:
        sys.exit(f"peers.py: unknown nets {unknown}; expected some of {NETS}")
    torch_version = None
    if not a.no_torch:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        for n in nets:
            torch_export_static(a.dir, n)
    rows = []
    for n in nets:
        dr, d1, orr, tr = [], [], [], []
        for k in range(a.rounds):
            dr.append(drive_net(a.drive, n, a.threads, a.iters, a.train_iters, train=not a.no_torch or a.scaling))
            if a.scaling:
                d1.append(drive_net(a.drive, n, 1, a.iters, a.train_iters, train=True))
            orr.append(ort_net(a.dir, n, a.threads, a.iters))
            if not a.no_torch:
                t, torch_version = torch_net(a.dir, n, a.threads, a.iters, a.train_iters, compile_train=not a.no_compile)
                tr.append(t)
            print(f"  {n} round {k + 1}: drive {dr[-1]['fps']:.1f} fps, ORT {orr[-1]['fps']:.1f} fps ({orr[-1]['best']})"
                  + (f", torch {tr[-1]['fps']:.1f} fps; training drive {dr[-1]['train_samples_per_s']:.1f}, "
                     f"torch {tr[-1]['train_samples_per_s']:.1f} samples/s ({tr[-1]['train_best']})" if tr else ""), file=sys.stderr)
        d = {key: med(dr, key) for key in ("fps", "streaming_fps", "train_samples_per_s", "train_peak_rss_mb")}
        one = {key: med(d1, key) for key in ("fps", "streaming_fps", "train_samples_per_s")}
        o = {key: med(orr, key) for key in ("fps", "fps_dynamic", "fps_batch1", "fps_torch_static", "streaming_fps")}
        t = {key: med(tr, key) for key in ("fps", "streaming_fps", "train_samples_per_s", "train_samples_per_s_eager",
                                           "train_samples_per_s_compiled", "compile_s", "max_abs_diff_vs_onnx")}
        eff = lambda key: None if one[key] is None or d[key] is None else d[key] / (a.threads * one[key])
        rows.append({
            "net": n, "drive_engine": dr[0]["engine"], "drive_isa": dr[0]["isa"],
            "drive_fps": d["fps"], "ort_fps": o["fps"], "drive_vs_ort": ratio(d["fps"], o["fps"]),
            "ort_fps_dynamic": o["fps_dynamic"], "ort_fps_batch1": o["fps_batch1"], "ort_fps_torch_static": o["fps_torch_static"],
            "torch_fps": t["fps"], "drive_vs_torch": ratio(d["fps"], t["fps"]),
            "drive_streaming_fps": d["streaming_fps"], "ort_streaming_fps": o["streaming_fps"],
            "torch_streaming_fps": t["streaming_fps"],
            "drive_streaming_vs_ort_windowed": ratio(d["streaming_fps"], o["fps"] if n == "frfcn" else None),
            "drive_train_samples_per_s": d["train_samples_per_s"], "torch_train_samples_per_s": t["train_samples_per_s"],
            "torch_train_eager": t["train_samples_per_s_eager"], "torch_train_compiled": t["train_samples_per_s_compiled"],
            "torch_compile_s": t["compile_s"],
            "drive_vs_torch_train": ratio(d["train_samples_per_s"], t["train_samples_per_s"]),
            "drive_train_peak_rss_mb": d["train_peak_rss_mb"],
            "drive_1thread": one if a.scaling else None,
            "efficiency": {"fps": eff("fps"), "streaming_fps": eff("streaming_fps"), "train": eff("train_samples_per_s")} if a.scaling else None,
            "torch_max_abs_diff_vs_onnx": t["max_abs_diff_vs_onnx"],
            "rounds": {"drive": dr, "drive_1thread": d1, "ort": orr, "torch": tr},
        })
    f = lambda v, p=1: "-" if v is None else f"{v:.{p}f}"
    print(f"batch-1 inference fps and training samples/s (batch 32, Adam), {a.threads} threads; ratio = drive / the strongest peer")
    print(f"{'net':<11} {'drive':>7} {'ORT':>7} {'ratio':>6} {'torch':>7} {'ratio':>6} | {'train drive':>11} {'torch':>7} {'ratio':>6}")
    for r in rows:
        print(f"{r['net']:<11} {f(r['drive_fps']):>7} {f(r['ort_fps']):>7} {f(r['drive_vs_ort'], 2):>6} {f(r['torch_fps']):>7} "
              f"{f(r['drive_vs_torch'], 2):>6} | {f(r['drive_train_samples_per_s']):>11} {f(r['torch_train_samples_per_s']):>7} "
              f"{f(r['drive_vs_torch_train'], 2):>6}")
    print("ONNX Runtime fps by graph (dynamic / batch fixed to 1 / torch.onnx static): "
          + "; ".join(f"{r['net']} {f(r['ort_fps_dynamic'])} / {f(r['ort_fps_batch1'])} / {f(r['ort_fps_torch_static'])}" for r in rows))
    if not a.no_torch:
        print("PyTorch training samples/s (eager / compiled, compile s): "
              + "; ".join(f"{r['net']} {f(r['torch_train_eager'])} / {f(r['torch_train_compiled'])}, {f(r['torch_compile_s'], 0)} s" for r in rows))
    if a.scaling:
        print(f"drive at 1 and {a.threads} threads (fps; train samples/s), parallel efficiency: "
              + "; ".join(f"{r['net']} {f(r['drive_1thread']['fps'])} -> {f(r['drive_fps'])} ({f(r['efficiency']['fps'], 2)}), "
                          f"train {f(r['drive_1thread']['train_samples_per_s'])} -> {f(r['drive_train_samples_per_s'])} "
                          f"({f(r['efficiency']['train'], 2)})" for r in rows))
    fr = next((r for r in rows if r["net"] == "frfcn"), None)
    if fr:
        print(f"frfcn streaming steps/s: drive {f(fr['drive_streaming_fps'])}, ORT {f(fr['ort_streaming_fps'])} (embed + head), "
              f"torch {f(fr['torch_streaming_fps'])}; drive streaming / ORT windowed = {f(fr['drive_streaming_vs_ort_windowed'], 2)}")
    if not a.no_torch:
        print("torch vs ONNX Runtime outputs, max abs diff: " + ", ".join(f"{r['net']} {r['torch_max_abs_diff_vs_onnx']:.1e}" for r in rows))
    result = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(), "cpus": os.cpu_count(), "threads": a.threads, "rounds": a.rounds,
        "onnxruntime": ort.__version__, "torch": torch_version, "rows": rows,
    }
    with open(os.path.join(a.dir, "peers.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    print(f"written {os.path.join(a.dir, 'peers.json')}")


def cpu_model():
    try:
        with open("/proc/cpuinfo") as fh:
            return next((l.split(":", 1)[1].strip() for l in fh if l.startswith("model name")), None)
    except OSError:
        return None


if __name__ == "__main__":
    main()
