#!/usr/bin/env python3
"""Check drive's ONNX exports with ONNX Runtime, independently of drive.

Usage: onnx_check.py MANIFEST.json

The manifest (written by tests/export.rs) names, per net, the exported
ONNX file(s), a raw little-endian float32 file of N input windows
[N, 36, 94, 168], and drive's own outputs [N, 12, 2] for those windows
computed at batch 1 and at batch 8. For each net this script

- runs onnx.checker.check_model (full check) on every file,
- runs the one-graph file in ONNX Runtime at batch 1 (window by window)
  and at batch 8, and compares each with drive's output at that batch,
- for F-RFCN's streaming pair, runs embed on every frame and head on the
  six embeddings, and compares with the one-graph file's output,

and prints one JSON object with the largest absolute differences. It
exits 0 when every difference is within the manifest's tolerances, 1
when one is not, and 77 (skip) when onnx, onnxruntime or numpy is missing.
With --fps it also times batch-1 inference (median of 50 runs after 5
warm-up runs, at the manifest's thread count).
"""
import json
import sys
import time

try:
    import numpy as np
    import onnx
    import onnxruntime as ort
except ImportError as e:  # pragma: no cover
    print(f"SKIP: onnx, onnxruntime and numpy are needed ({e})")
    sys.exit(77)


def session(path, threads):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])


def run_batched(sess, x, batch):
    name = sess.get_inputs()[0].name
    out = [sess.run(None, {name: x[i : i + batch]})[0] for i in range(0, len(x), batch)]
    return np.concatenate(out)


def fps(sess, x):
    name = sess.get_inputs()[0].name
    one = x[:1]
    for _ in range(5):
        sess.run(None, {name: one})
    times = []
    for _ in range(50):
        t = time.perf_counter()
        sess.run(None, {name: one})
        times.append(time.perf_counter() - t)
    return 1.0 / float(np.median(times))


def check_net(net, threads, want_fps):
    for p in [net["onnx"]] + net.get("streaming", []):
        onnx.checker.check_model(onnx.load(p), full_check=True)
    n = net["windows"]
    x = np.fromfile(net["inputs"], dtype="<f4").reshape(n, 36, 94, 168)
    b1 = np.fromfile(net["drive_batch1"], dtype="<f4").reshape(n, 12, 2)
    b8 = np.fromfile(net["drive_batch8"], dtype="<f4").reshape(n, 12, 2)
    sess = session(net["onnx"], threads)
    meta = {p.key: p.value for p in onnx.load(net["onnx"]).metadata_props}
    ort1 = run_batched(sess, x, 1)
    ort8 = run_batched(sess, x, 8)
    res = {
        "net": net["name"],
        "windows": n,
        "max_abs_diff_batch1": float(np.abs(ort1 - b1).max()),
        "max_abs_diff_batch8": float(np.abs(ort8 - b8).max()),
        "output_range": [float(ort1.min()), float(ort1.max())],
        "metadata_net": meta.get("drive.net"),
    }
    if net.get("streaming"):
        embed, head = (session(p, threads) for p in net["streaming"])
        frames = x.reshape(n * 6, 6, 94, 168)
        e = run_batched(embed, frames, 8 * 6).reshape(n, 6, 32)
        chained = run_batched(head, e, 8)
        res["max_abs_diff_streaming"] = float(np.abs(chained - ort8).max())
        if want_fps:
            res["ort_streaming_fps"] = 1.0 / (1.0 / fps(embed, frames) + 1.0 / fps(head, e))
    if want_fps:
        res["ort_fps_batch1"] = fps(sess, x)
    return res


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        print(__doc__)
        sys.exit(2)
    manifest = json.load(open(args[0]))
    tol, tol_stream = manifest["tolerance"], manifest["streaming_tolerance"]
    threads = manifest.get("threads", 2)
    results = [check_net(net, threads, "--fps" in sys.argv) for net in manifest["nets"]]
    ok = all(
        r["max_abs_diff_batch1"] <= tol
        and r["max_abs_diff_batch8"] <= tol
        and r.get("max_abs_diff_streaming", 0.0) <= tol_stream
        and r["metadata_net"] == net["name"]
        for r, net in zip(results, manifest["nets"])
    )
    print(json.dumps({"onnxruntime": ort.__version__, "onnx": onnx.__version__, "ok": ok, "results": results}, indent=1))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
