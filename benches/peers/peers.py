#!/usr/bin/env python3
"""drive beside ONNX Runtime and PyTorch eager on the same four nets.

Usage (benches/peers/run.sh calls it): peers.py --dir DIR --drive BIN [--threads 2] [--rounds 3] [--no-torch]

DIR holds what run.sh made: NET.onnx (and frfcn.embed/head.onnx) and
NET.safetensors from `drive export`. This script times, net by net and in
--rounds alternating rounds (so a slow minute of a shared machine hits all
of them alike), `drive bench` (batch-1 inference; with torch also `drive
bench --train`), ONNX Runtime on drive's own ONNX files, and PyTorch eager
on torch_nets.py loaded from drive's safetensors (after checking its outputs
against ONNX Runtime's), all at --threads. It prints one table of ratios
(drive / peer: above 1 means drive is faster) and writes DIR/peers.json.
Each figure is the median over rounds of per-round medians.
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


def ort_session(path, threads):
    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    return ort.InferenceSession(path, sess_options=o, providers=["CPUExecutionProvider"])


def ort_net(d, n, threads, iters):
    rng = np.random.default_rng(1)
    x = (rng.random((1,) + SHAPE, dtype=np.float32) - 0.5)
    s = ort_session(os.path.join(d, f"{n}.onnx"), threads)
    r = {"fps": median_rate(lambda: s.run(None, {"frames": x}), iters, 10)}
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


def torch_net(d, n, threads, iters, train_iters):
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
        r["train_samples_per_s"] = median_rate(step, train_iters, 2, per_call=32.0)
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
    ap.add_argument("--no-torch", action="store_true")
    a = ap.parse_args()
    torch_version = None
    if not a.no_torch:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    rows = []
    for n in NETS:
        dr, orr, tr = [], [], []
        for k in range(a.rounds):
            dr.append(drive_net(a.drive, n, a.threads, a.iters, a.train_iters, train=not a.no_torch))
            orr.append(ort_net(a.dir, n, a.threads, a.iters))
            if not a.no_torch:
                t, torch_version = torch_net(a.dir, n, a.threads, a.iters, a.train_iters)
                tr.append(t)
            print(f"  {n} round {k + 1}: drive {dr[-1]['fps']:.1f} fps, ORT {orr[-1]['fps']:.1f} fps"
                  + (f", torch {tr[-1]['fps']:.1f} fps; training drive {dr[-1]['train_samples_per_s']:.1f}, "
                     f"torch {tr[-1]['train_samples_per_s']:.1f} samples/s" if tr else ""), file=sys.stderr)
        d = {key: med(dr, key) for key in ("fps", "streaming_fps", "train_samples_per_s", "train_peak_rss_mb")}
        o = {key: med(orr, key) for key in ("fps", "streaming_fps")}
        t = {key: med(tr, key) for key in ("fps", "streaming_fps", "train_samples_per_s", "max_abs_diff_vs_onnx")}
        rows.append({
            "net": n, "drive_engine": dr[0]["engine"], "drive_isa": dr[0]["isa"],
            "drive_fps": d["fps"], "ort_fps": o["fps"], "drive_vs_ort": ratio(d["fps"], o["fps"]),
            "torch_fps": t["fps"], "drive_vs_torch": ratio(d["fps"], t["fps"]),
            "drive_streaming_fps": d["streaming_fps"], "ort_streaming_fps": o["streaming_fps"],
            "torch_streaming_fps": t["streaming_fps"],
            "drive_streaming_vs_ort_windowed": ratio(d["streaming_fps"], o["fps"] if n == "frfcn" else None),
            "drive_train_samples_per_s": d["train_samples_per_s"], "torch_train_samples_per_s": t["train_samples_per_s"],
            "drive_vs_torch_train": ratio(d["train_samples_per_s"], t["train_samples_per_s"]),
            "drive_train_peak_rss_mb": d["train_peak_rss_mb"],
            "torch_max_abs_diff_vs_onnx": t["max_abs_diff_vs_onnx"],
            "rounds": {"drive": dr, "ort": orr, "torch": tr},
        })
    f = lambda v, p=1: "-" if v is None else f"{v:.{p}f}"
    print(f"batch-1 inference fps and training samples/s (batch 32, Adam), {a.threads} threads; ratio = drive / peer")
    print(f"{'net':<11} {'drive':>7} {'ORT':>7} {'ratio':>6} {'torch':>7} {'ratio':>6} | {'train drive':>11} {'torch':>7} {'ratio':>6}")
    for r in rows:
        print(f"{r['net']:<11} {f(r['drive_fps']):>7} {f(r['ort_fps']):>7} {f(r['drive_vs_ort'], 2):>6} {f(r['torch_fps']):>7} "
              f"{f(r['drive_vs_torch'], 2):>6} | {f(r['drive_train_samples_per_s']):>11} {f(r['torch_train_samples_per_s']):>7} "
              f"{f(r['drive_vs_torch_train'], 2):>6}")
    fr = next(r for r in rows if r["net"] == "frfcn")
    print(f"frfcn streaming steps/s: drive {f(fr['drive_streaming_fps'])}, ORT {f(fr['ort_streaming_fps'])} (embed + head), "
          f"torch {f(fr['torch_streaming_fps'])}; drive streaming / ORT windowed = {f(fr['drive_streaming_vs_ort_windowed'], 2)}")
    if not a.no_torch:
        print("torch vs ONNX Runtime outputs, max abs diff: " + ", ".join(f"{r['net']} {r['torch_max_abs_diff_vs_onnx']:.1e}" for r in rows))
    result = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(), "threads": a.threads, "rounds": a.rounds, "onnxruntime": ort.__version__,
        "torch": torch_version, "rows": rows,
    }
    with open(os.path.join(a.dir, "peers.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    print(f"written {os.path.join(a.dir, 'peers.json')}")


if __name__ == "__main__":
    main()
