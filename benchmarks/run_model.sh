#!/usr/bin/env bash
# Whole-model benchmark, AeroLite vs PyTorch vs ONNX Runtime on the same machine, in one run:
#   benchmarks/run_model.sh [--threads 2] [--iters 5] [--quick] [--tasks infer,train] [--no-torch] [--no-ort] [--out FILE]
#   benchmarks/run_model.sh --scaling [--threads 2] [--iters 5]
# Builds build-bench/ in Release with -march=native (targets aerolite-bench, aerolite-info and, when the ONNX
# library is installed, aerolite-export), writes untrained default-model weights once (aerolite-info --save-init,
# seed 0), exports them once to ONNX with aerolite-export (the graph aerolite-infer runs, DeformConv at opset 19;
# its parity with aerolite-infer in ONNX Runtime is the test onnx_export_parity), installs onnxruntime-node into
# benchmarks/node_modules if missing, then runs, each in its own process, with the same weights, input size and thread count:
#   infer 640x640 batch 1: AeroLite, PyTorch (eager or frozen, the faster), ONNX Runtime
#   train 320x320 batch 8: AeroLite, PyTorch (forward, full loss, backward, Adam step)
# and prints a Markdown table with the ratios next to the speed issue's goals, and AeroLite's share of
# the measured FMA peak (aerolite-bench peak), then AeroLite's inference profile (aerolite-bench infer
# --profile: time, GFLOP/s and % of the peak per layer kind, the 20 slowest nodes). --quick: inference at 320x320 and training at batch 2.
# --scaling: AeroLite only, inference at 320 for batch 1, 8, 32 and at 640 and 960 for batch 1, on 1 and
# --threads threads: time per image and the speed-up. Peers are optional: without Debian's python3-torch
# (AEROLITE_WITH_TORCH=1 scripts/setup.sh), or without node/npm or aerolite-export (libonnx-dev libprotobuf-dev)
# their columns show "-" and a note says why.
# All JSON lines go to one file (printed at the end; default build-bench/model-bench/results-DATE.jsonl).
# PyTorch gets OpenBLAS when the system's libblas.so.3 is the slow reference BLAS (TORCH_BLAS=system: keep it);
# --no-torch / --no-ort skip a peer; BUILD_DIR (build-bench) moves the build and the work files.
set -euo pipefail
SELF="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
cd "$(dirname "$0")/.."

THREADS=2 ITERS=5 QUICK=0 SCALING=0 TASKS=infer,train OUT="" NO_TORCH=0 NO_ORT=0
usage() { sed -n '2,/^set -/p' "$SELF" | grep '^#' | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) THREADS=$2; shift 2 ;;
    --iters) ITERS=$2; shift 2 ;;
    --quick) QUICK=1; shift ;;
    --scaling) SCALING=1; shift ;;
    --tasks) TASKS=$2; shift 2 ;;
    --no-torch) NO_TORCH=1; shift ;;
    --no-ort) NO_ORT=1; shift ;;
    --out) OUT=$2; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "run_model.sh: unknown option '$1'" >&2; usage >&2; exit 2 ;;
  esac
done
INFER_IMGSZ=640 INFER_BATCH=1 TRAIN_IMGSZ=320 TRAIN_BATCH=8
if [ "$QUICK" = 1 ]; then INFER_IMGSZ=320; TRAIN_BATCH=2; fi

BUILD=${BUILD_DIR:-build-bench}
WORK=$BUILD/model-bench
mkdir -p "$WORK/logs"
OUT=${OUT:-$WORK/results-$(date +%Y%m%d-%H%M%S).jsonl}
: > "$OUT"
PY=/usr/bin/python3
[ -x "$PY" ] || PY=python3  # compare_model.py needs the standard library only

log() { echo "[run_model] $*" >&2; }
jsonl() { "$PY" -c 'import json,sys; print(json.dumps({sys.argv[1]: sys.argv[2]}))' "$1" "$2" >> "$OUT"; }
note() { log "note: $1"; jsonl note "$1"; }

# ---- build --------------------------------------------------------------------------------------
log "building $BUILD (Release, native ISA): aerolite-bench aerolite-info aerolite-export"
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DAEROLITE_NATIVE=ON -DAEROLITE_BUILD_TESTS=OFF -DAEROLITE_BUILD_BENCHMARKS=ON > "$WORK/logs/cmake.log" 2>&1 \
  || { tail -30 "$WORK/logs/cmake.log" >&2; exit 1; }
cmake --build "$BUILD" -j "$(nproc)" --target aerolite-bench aerolite-info > "$WORK/logs/build.log" 2>&1 \
  || { tail -40 "$WORK/logs/build.log" >&2; exit 1; }
BENCH=$BUILD/benchmarks/aerolite-bench
INFO=$(find "$BUILD" -name aerolite-info -type f -perm -u+x | head -1)
# the ONNX Runtime peer's file (optional: the ONNX library; a failed or skipped target leaves EXPORT empty)
cmake --build "$BUILD" -j "$(nproc)" --target aerolite-export >> "$WORK/logs/build.log" 2>&1 || true
EXPORT=$(find "$BUILD" -name aerolite-export -type f -perm -u+x | head -1)
[ -x "$BENCH" ] && [ -n "$INFO" ] || { echo "run_model.sh: aerolite-bench or aerolite-info not built" >&2; exit 1; }

CPU=$(lscpu | sed -n 's/^Model name:\s*//p' | head -1)
ISA=$(grep -o -m1 -w 'avx512f\|avx2' /proc/cpuinfo | sort -u | tr '\n' ' ' || true)
LOAD=$(cut -d' ' -f1-3 /proc/loadavg)
jsonl machine "CPU: $CPU, $(nproc) cores (${ISA:-no AVX2}); $(date -u '+%Y-%m-%d %H:%M UTC'); load average before the run: $LOAD; commit $(git rev-parse --short HEAD 2>/dev/null || echo '?')$(git diff --quiet HEAD -- 2>/dev/null || echo ' + local changes')"

# one run in its own process; its last JSON line is appended to $OUT with impl / section added
run() {  # run NAME IMPL SECTION CMD...
  local name=$1 impl=$2 section=$3; shift 3
  local logf="$WORK/logs/$name.log" line
  log "$name: $*"
  local rc=0
  "$@" > "$logf.out" 2> "$logf" || rc=$?
  if [ "$rc" != 0 ]; then
    note "$name failed (exit status $rc): see $logf"
    tail -5 "$logf" >&2
    return 0
  fi
  line=$(grep '^{' "$logf.out" | tail -1 || true)
  if [ -z "$line" ]; then note "$name printed no JSON line: see $logf"; return 0; fi
  "$PY" -c 'import json,sys
r = json.loads(sys.argv[1]); r.setdefault("impl", sys.argv[2])
if sys.argv[3]: r["section"] = sys.argv[3]
print(json.dumps(r))' "$line" "$impl" "$section" | tee -a "$OUT" >&2
}

# ---- measured FMA peak (when aerolite-bench has the task) ----------------------------------------
peak() {  # peak THREADS
  if "$BENCH" peak --threads "$1" > "$WORK/logs/peak-$1.out" 2> "$WORK/logs/peak-$1.log" \
     && grep -q '"gflops"' "$WORK/logs/peak-$1.out"; then
    grep '^{' "$WORK/logs/peak-$1.out" | tail -1 | tee -a "$OUT" >&2
  else
    log "aerolite-bench has no usable 'peak' task: no FMA peak"
  fi
}

# ---- weights, shared by all three -----------------------------------------------------------------
WEIGHTS=$WORK/aerolite-mdnet-init-seed0.safetensors
if [ ! -s "$WEIGHTS" ]; then
  log "writing untrained default-model weights (seed 0): $WEIGHTS"
  "$INFO" --config models/aerolite-mdnet.json --save-init "$WEIGHTS" --seed 0 > "$WORK/logs/weights.log" 2>&1 \
    || { cat "$WORK/logs/weights.log" >&2; exit 1; }
fi
OURS_W=()
if "$BENCH" --help 2>&1 | grep -q -- '--weights'; then
  OURS_W=(--weights "$WEIGHTS")
else
  note "this aerolite-bench has no --weights: AeroLite runs its own seeded random weights (same architecture; speed does not depend on the values)"
fi

if [ "$SCALING" = 1 ]; then
  TLIST=(1)
  [ "$THREADS" != 1 ] && TLIST+=("$THREADS")
  for t in "${TLIST[@]}"; do peak "$t"; done
  for shape in 320:1 320:8 320:32 640:1 960:1; do
    s=${shape%:*} b=${shape#*:}
    for t in "${TLIST[@]}"; do
      run "scaling-infer-$s-b$b-t$t" aerolite scaling "$BENCH" infer --imgsz "$s" --batch "$b" --threads "$t" --iters "$ITERS" "${OURS_W[@]}"
    done
  done
  log "results: $OUT"
  "$PY" benchmarks/compare_model.py "$OUT"
  echo
  echo "JSON lines: $OUT"
  exit 0
fi

# ---- peers: PyTorch (Debian python3-torch), ONNX Runtime (onnxruntime-node from npm) ---------------
HAVE_TORCH=0 HAVE_ORT=0
if [ "$NO_TORCH" = 1 ]; then note "PyTorch: not measured (--no-torch)"
elif /usr/bin/python3 -c "import torch, torchvision" 2>/dev/null; then HAVE_TORCH=1
else note "PyTorch: not measured (no torch/torchvision for /usr/bin/python3; AEROLITE_WITH_TORCH=1 scripts/setup.sh installs Debian's python3-torch)"; fi
# PyTorch's BLAS. Debian's python3-torch links libblas.so.3, which is the netlib reference BLAS unless an
# optimised one is installed: its non-oneDNN convolutions (1x1 on one thread, small maps at batch 1) and
# torchvision's deform_conv2d GEMMs then run about 10x slower than with OpenBLAS. A fair peer needs OpenBLAS:
# TORCH_BLAS=openblas (default) uses Debian's libopenblas0-openmp for the PyTorch processes alone, through
# LD_LIBRARY_PATH, from /usr/lib/x86_64-linux-gnu/openblas-openmp when installed, else from a private copy
# unpacked from the package (apt-get download) into $WORK/openblas; TORCH_BLAS=system keeps the system's.
TORCH_LD=""
if [ "$HAVE_TORCH" = 1 ] && [ "${TORCH_BLAS:-openblas}" = openblas ]; then
  CUR_BLAS=$(env -u OPENBLAS_CORETYPE /usr/bin/python3 -c 'import sys; sys.path.insert(0, "benchmarks"); import model_torch; print(model_torch.blas_library())' 2>/dev/null || echo "?")
  if [[ "$CUR_BLAS" == reference* ]]; then
    OBSUB=usr/lib/x86_64-linux-gnu/openblas-openmp
    if [ -e "/$OBSUB/libblas.so.3" ]; then
      TORCH_LD=/$OBSUB
    else
      if [ ! -e "$WORK/openblas/$OBSUB/libblas.so.3" ] && command -v apt-get > /dev/null && command -v dpkg-deb > /dev/null; then
        log "PyTorch is on the reference BLAS: unpacking Debian's libopenblas0-openmp into $WORK/openblas (not installed system-wide)"
        rm -rf "$WORK/openblas" && mkdir -p "$WORK/openblas/deb"
        (cd "$WORK/openblas/deb" && apt-get download libopenblas0-openmp && dpkg-deb -x libopenblas0-openmp_*.deb ..) \
          > "$WORK/logs/openblas.log" 2>&1 || true
      fi
      [ -e "$WORK/openblas/$OBSUB/libblas.so.3" ] && TORCH_LD=$(cd "$WORK/openblas/$OBSUB" && pwd)
    fi
    if [ -n "$TORCH_LD" ]; then
      note "PyTorch: the system's libblas.so.3 is the netlib reference BLAS; the PyTorch runs use OpenBLAS (openmp) from $TORCH_LD instead (LD_LIBRARY_PATH; TORCH_BLAS=system keeps the reference BLAS)"
    else
      note "PyTorch runs on the netlib reference BLAS, about 10x slower than with OpenBLAS: NOT a fair peer (apt-get install libopenblas0-openmp)"
    fi
  fi
fi
# OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE (set on some machines here) slow PyTorch down: unset them for it alone.
TORCH_ENV=(env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE OPENBLAS_NUM_THREADS="$THREADS")
[ -n "$TORCH_LD" ] && TORCH_ENV+=(LD_LIBRARY_PATH="$TORCH_LD${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}")

if [ "$NO_ORT" = 1 ]; then
  note "ONNX Runtime: not measured (--no-ort)"
elif [[ ",$TASKS," == *",infer,"* ]]; then
  if ! command -v node > /dev/null; then
    note "ONNX Runtime: not measured (no node; apt-get install nodejs npm)"
  else
    if [ ! -d benchmarks/node_modules/onnxruntime-node ]; then
      if command -v npm > /dev/null; then
        log "installing onnxruntime-node into benchmarks/node_modules (npm install --ignore-scripts)"
        (cd benchmarks && npm install --ignore-scripts --no-audit --no-fund) > "$WORK/logs/npm.log" 2>&1 \
          || note "npm install failed: see $WORK/logs/npm.log"
      else
        note "ONNX Runtime: not measured (no npm to install onnxruntime-node)"
      fi
    fi
    if [ -d benchmarks/node_modules/onnxruntime-node ]; then
      if [ -z "$EXPORT" ]; then
        note "ONNX Runtime: not measured (aerolite-export was not built: it needs the ONNX library, apt-get install libonnx-dev libprotobuf-dev)"
      else
        ONNX=$WORK/aerolite-mdnet-$INFER_IMGSZ.onnx
        if [ ! -s "$ONNX" ] || [ "$WEIGHTS" -nt "$ONNX" ] || [ "$EXPORT" -nt "$ONNX" ]; then
          log "exporting the weights to ONNX at ${INFER_IMGSZ}x$INFER_IMGSZ with aerolite-export: $ONNX"
          "$EXPORT" --weights "$WEIGHTS" --onnx "$ONNX" --imgsz "$INFER_IMGSZ" > "$WORK/logs/onnx-export.log" 2>&1 \
            || { tail -5 "$WORK/logs/onnx-export.log" >&2; note "ONNX export failed: see $WORK/logs/onnx-export.log"; rm -f "$ONNX"; }
        fi
        if [ -s "$ONNX" ]; then
          HAVE_ORT=1
          ORTV=$(node -p "require('./benchmarks/node_modules/onnxruntime-node/package.json').version")
          note "ONNX Runtime: onnxruntime-node $ORTV (CPU execution provider, intra-op threads $THREADS, inter-op 1, graph optimization 'all'); ONNX file $ONNX written by aerolite-export (opset 19, DeformConv; the graph aerolite-infer runs, within 1e-4 of its output range in the test onnx_export_parity)"
        fi
      fi
    fi
  fi
fi

# ---- the runs, in sequence, one process each ----------------------------------------------------
peak "$THREADS"
if [[ ",$TASKS," == *",infer,"* ]]; then
  A=(--imgsz "$INFER_IMGSZ" --batch "$INFER_BATCH" --threads "$THREADS" --iters "$ITERS")
  run "infer-aerolite" aerolite "" "$BENCH" infer "${A[@]}" "${OURS_W[@]}"
  [ "$HAVE_TORCH" = 1 ] && run "infer-pytorch" pytorch "" "${TORCH_ENV[@]}" /usr/bin/python3 benchmarks/model_torch.py --task infer --weights "$WEIGHTS" "${A[@]}"
  [ "$HAVE_ORT" = 1 ] && run "infer-onnxruntime" onnxruntime "" node benchmarks/ort_bench.js --model "$ONNX" "${A[@]}"
fi
if [[ ",$TASKS," == *",train,"* ]]; then
  A=(--imgsz "$TRAIN_IMGSZ" --batch "$TRAIN_BATCH" --threads "$THREADS" --iters "$ITERS")
  run "train-aerolite" aerolite "" "$BENCH" train "${A[@]}" "${OURS_W[@]}"
  [ "$HAVE_TORCH" = 1 ] && run "train-pytorch" pytorch "" "${TORCH_ENV[@]}" /usr/bin/python3 benchmarks/model_torch.py --task train --weights "$WEIGHTS" "${A[@]}"
fi
PROFILE_OUT=""
if [[ ",$TASKS," == *",infer,"* ]]; then
  # profile evidence: where AeroLite's inference time goes, per layer kind and slowest node
  log "infer-profile: $BENCH infer --profile (same input, weights and threads)"
  PROFILE_OUT=$WORK/logs/infer-profile.out
  "$BENCH" infer --profile --imgsz "$INFER_IMGSZ" --batch "$INFER_BATCH" --threads "$THREADS" --iters "$ITERS" "${OURS_W[@]}" \
    > "$PROFILE_OUT" 2> "$WORK/logs/infer-profile.log" || { note "infer-profile failed: see $WORK/logs/infer-profile.log"; PROFILE_OUT=""; }
fi
note "timing: median of $ITERS iterations after 1 warm-up, each task in its own process (peak RSS per process); load average after the run: $(cut -d' ' -f1-3 /proc/loadavg)"
[ "$QUICK" = 1 ] && note "--quick: inference at ${INFER_IMGSZ}x$INFER_IMGSZ and training at batch $TRAIN_BATCH (the goals are for 640 / batch 8)"

"$PY" benchmarks/compare_model.py "$OUT"
if [ -n "$PROFILE_OUT" ]; then
  echo
  echo "AeroLite inference, ${INFER_IMGSZ}x$INFER_IMGSZ batch $INFER_BATCH: where the time goes (aerolite-bench infer --profile; what it means for the goals and the plan: docs/PERFORMANCE.md)"
  grep -v '^{' "$PROFILE_OUT"
fi
echo
echo "JSON lines: $OUT"
