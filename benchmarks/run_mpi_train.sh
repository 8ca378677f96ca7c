#!/usr/bin/env bash
# Data-parallel scaling on one machine: training images/s of 1 process x 2 threads against 2 MPI ranks x 1
# thread (mpirun), the same global batch, data and recipe, and the gradient allreduce time per optimizer step.
#   benchmarks/run_mpi_train.sh [--imgsz 320] [--batch 8] [--images 96] [--epochs 2] [--cfg models/aerolite-mdnet.json]
# Run it on a quiet machine (nothing else on the cores). Builds aerolite-train (Release, -march=native, MPI) in
# $BUILD_DIR (default build-bench; JOBS parallel jobs, default nproc), trains on a generated toy dataset of --images images, and reports the last
# epoch's images/s (the first warms up allocations and caches) from each run's results.json, and the allreduce
# line of the 2-rank run. Prints a Markdown table row for docs/TRAINING.md "Training on several machines".
set -euo pipefail
cd "$(dirname "$0")/.."
imgsz=320 batch=8 images=96 epochs=2 cfg=models/aerolite-mdnet.json
usage() { echo "usage: benchmarks/run_mpi_train.sh [--imgsz N] [--batch B] [--images N] [--epochs E] [--cfg MODEL.json]" >&2; exit 2; }
while (($#)); do  # --NAME VALUE for the variables above
  (($# >= 2)) || usage
  case "${1#--}" in imgsz | batch | images | epochs | cfg) printf -v "${1#--}" '%s' "$2" ;; *) usage ;; esac
  shift 2
done
((batch % 2 == 0)) || { echo "--batch $batch: the global batch must split over the 2 ranks" >&2; exit 2; }
BUILD=${BUILD_DIR:-build-bench}
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DAEROLITE_NATIVE=ON -DAEROLITE_MPI=ON >/dev/null
cmake --build "$BUILD" -j "${JOBS:-$(nproc)}" --target aerolite-train make_toy_dataset >/dev/null
if [[ $(id -u) -eq 0 ]]; then export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1; fi
out=$(mktemp -d /tmp/mpi-bench.XXXXXX)
trap 'rm -rf "$out"' EXIT
"$BUILD/tests/make_toy_dataset" "$out/data" "$images" "$imgsz" 1
# Validation only after the last epoch, on 2 images: it runs on rank 0 alone and is not part of images/s.
args=(--data "$out/data" --cfg "$cfg" --imgsz "$imgsz" --batch "$batch" --epochs "$epochs" --set val_images=2
      --set "val_every=$epochs" --no-progress)
echo "CPU: $(lscpu | sed -n 's/^Model name:\s*//p' | head -1), $(nproc) cores; imgsz $imgsz, global batch $batch, $images images, $epochs epochs"
"$BUILD/train/aerolite-train" "${args[@]}" --threads 2 --workers 2 --out "$out/one" > "$out/one.log" 2>&1 ||
  { cat "$out/one.log"; exit 1; }
# --bind-to none: each rank's loader thread may run on either core, as the single process's threads do.
mpirun --oversubscribe --bind-to none -np 2 "$BUILD/train/aerolite-train" "${args[@]}" --threads 1 --workers 1 \
  --out "$out/two" > "$out/two.log" 2>&1 || { cat "$out/two.log"; exit 1; }
ips() { python3 -c "import json,sys; print('%.2f' % json.load(open(sys.argv[1]))['epochs'][-1]['img_per_s'])" "$1/results.json"; }
one=$(ips "$out/one") two=$(ips "$out/two")
allreduce=$(grep "allreduce:" "$out/two.log" | tail -1 | sed 's/^ *allreduce: //')
ratio=$(python3 -c "print('%.2f' % ($two / $one))")
echo "1 process x 2 threads: $one images/s"
echo "2 ranks x 1 thread:    $two images/s ($ratio x)"
echo "allreduce (last epoch): $allreduce"
echo
echo "| imgsz | global batch | 1 process x 2 threads | 2 ranks x 1 thread | ratio | allreduce per optimizer step (of it waiting) |"
echo "|---|---|---|---|---|---|"
cell=$(sed -E 's/^([0-9.]+) ms per optimizer step, ([0-9.]+) ms of it waiting.*/\1 ms (\2 ms)/' <<< "$allreduce")
echo "| $imgsz | $batch | $one images/s | $two images/s | ${ratio}x | $cell |"
