#!/usr/bin/env bash
# Prints the SPN latency table (p50/p99, batch 1 and 16, N = 64) and the training
# throughput on the GPU, for the Rust predictor and for PyTorch eager, on a machine with CUDA.
#   gpu-predictor/bench-gpu.sh
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here/.."
source scripts/env.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target/predictor}"
python -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else "no CUDA device visible to PyTorch")'
echo "== Rust (tch), CUDA"
SPN_BENCH_DEVICE=cuda cargo bench -p shapeservo-gpu-predictor --bench inference -- --warm-up-time 1 --measurement-time 3 2>&1 \
  | grep -E 'SPN_LATENCY|time:' || true
echo "== PyTorch eager, CUDA"
(cd gpu-predictor/python && python bench_spn.py --device cuda --iters 500)
echo "== Training throughput, Rust (tch), CUDA"
SPN_BENCH_DEVICE=cuda cargo bench -p shapeservo-gpu-predictor --bench train_throughput -- 1000 4
echo "== Training throughput, PyTorch eager, CUDA"
(cd gpu-predictor/python && python bench_train.py --device cuda --samples 1000 --epochs 4)
