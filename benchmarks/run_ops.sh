#!/usr/bin/env bash
# Op benchmark, AeroLite vs PyTorch on the same machine in the same run:
#   benchmarks/run_ops.sh [--threads T] [--iters K] [--filter SUBSTR]
# Builds Release with -march=native in build-bench/, runs bench_ops, then (when Debian's
# python3-torch is installed) bench_ops_torch.py with the same shapes and thread count, and prints
# a side-by-side table with the speed-up (PyTorch ms / AeroLite ms).
set -euo pipefail
cd "$(dirname "$0")/.."
ARGS=("$@")
BUILD=${BUILD_DIR:-build-bench}
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DAEROLITE_NATIVE=ON -DAEROLITE_BUILD_TESTS=OFF -DAEROLITE_BUILD_BENCHMARKS=ON >/dev/null
cmake --build "$BUILD" -j "$(nproc)" --target bench_ops >/dev/null
OUT=$(mktemp -d)
echo "CPU: $(lscpu | sed -n 's/^Model name:\s*//p' | head -1), $(nproc) cores"
"$BUILD/benchmarks/bench_ops" "${ARGS[@]}" | tee "$OUT/aerolite.jsonl" >/dev/null
if /usr/bin/python3 -c "import torch, torchvision" 2>/dev/null; then
  # OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE (set on some machines here) slow PyTorch down: unset them for it alone.
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE /usr/bin/python3 benchmarks/bench_ops_torch.py "${ARGS[@]}" > "$OUT/pytorch.jsonl"
else
  echo "(PyTorch not installed: AEROLITE_WITH_TORCH=1 scripts/setup.sh installs Debian's python3-torch)"
  : > "$OUT/pytorch.jsonl"
fi
python3 benchmarks/compare.py "$OUT/aerolite.jsonl" "$OUT/pytorch.jsonl"
