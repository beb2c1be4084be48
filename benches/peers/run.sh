#!/usr/bin/env bash
# drive beside ONNX Runtime and PyTorch eager on the same four nets, all at
# the same thread count, in one run: benches/peers/run.sh [--no-torch]
#
# Makes its own venv (target/peers-venv, or $VENV) with numpy, onnxruntime,
# onnx (and torch + safetensors unless --no-torch), builds drive, exports
# the shipped nets in models/ to ONNX and safetensors, measures drive's
# batch-1 inference (and training, with torch) and hands over to peers.py,
# which times the peers and prints the ratios. Results: target/peers/.
# THREADS (default 2) sets the thread count for all three.
set -euo pipefail
cd "$(dirname "$0")/../.."
torch=1
[[ "${1:-}" == "--no-torch" ]] && torch=0
threads="${THREADS:-2}"
out=target/peers
venv="${VENV:-target/peers-venv}"
mkdir -p "$out"

pkgs=(numpy onnxruntime onnx)
[[ $torch == 1 ]] && pkgs+=(torch safetensors)
[[ -x "$venv/bin/python" ]] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check "${pkgs[@]}"

cargo build --release -q
drive=target/release/drive
for net in fcn squeezefcn frfcn nvidia; do
  extra=()
  [[ $net == frfcn ]] && extra=(--streaming)
  "$drive" export --checkpoint "models/$net" --onnx "$out/$net.onnx" "${extra[@]}" --safetensors "$out/$net.safetensors" >/dev/null
done
"$drive" bench --threads "$threads" --iters 30 --warmup 5 --json-out "$out/drive-inference.json" >/dev/null
rm -f "$out/drive-train.json"
if [[ $torch == 1 ]]; then
  "$drive" bench --train --threads "$threads" --iters 5 --warmup 1 --json-out "$out/drive-train.json" >/dev/null
  "$venv/bin/python" benches/peers/peers.py --dir "$out" --threads "$threads"
else
  "$venv/bin/python" benches/peers/peers.py --dir "$out" --threads "$threads" --no-torch
fi
