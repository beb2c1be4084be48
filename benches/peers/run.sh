#!/usr/bin/env bash
# drive beside ONNX Runtime and PyTorch (eager and torch.compile) on the
# same four nets, all at the same thread count, in one run:
#   benches/peers/run.sh [--no-torch] [--no-compile] [--scaling] [--nets fcn,nvidia]
# (the options are peers.py's, passed through).
#
# Makes its own venv (target/peers-venv, or $VENV) with numpy, onnxruntime,
# onnx (and torch + safetensors unless --no-torch), builds drive, exports
# the shipped nets in models/ to ONNX and safetensors and hands over to
# peers.py, which times drive and the peers in alternating rounds and
# prints the ratios. Results: target/peers/. THREADS (default 2) sets the
# thread count for all three, ROUNDS (default 3) the rounds.
set -euo pipefail
cd "$(dirname "$0")/../.."
torch=1
for a in "$@"; do [[ $a == --no-torch ]] && torch=0; done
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
args=(--dir "$out" --drive "$drive" --threads "$threads" --rounds "${ROUNDS:-3}")
"$venv/bin/python" benches/peers/peers.py "${args[@]}" "$@"
