#!/usr/bin/env bash
# The embedded build end to end (docs/EMBEDDED.md): builds the static native and aarch64 binaries
# with the CMake presets (scripts/build-embedded.sh), checks that the aarch64 one is a static
# AArch64 ELF built without -march=native, runs both (the aarch64 one under qemu-aarch64) on the
# same weights, PNG frames and input tensor, and compares:
#   --source JSON lines: same number of detections, same classes, boxes within 0.5 px, scores within
#                        1e-3, same deviating / rule / alert state, frame by frame;
#   --dump-raw outputs:  max|native - aarch64| <= 1e-4 * max|native| per head output (float
#                        reductions differ by ISA: aarch64 fuses multiply-adds);
# and, when the OpenCV build's aerolite-infer is given, that the minimal (stb_image) build writes the
# same JSON lines as the OpenCV build, latency aside.
#
# With AEROLITE_QUANTIZE, the same weights quantized to int8 (calibrated on the frames) run on both: the
# native binary on its best int8 kernel (AVX512-VNNI here), the aarch64 one on the portable kernel. The
# int32 sums are exact on both; only the float layers and epilogues round differently by ISA, as above, so
# the int8 outputs are held to the float comparisons' tolerances (raw 1e-4 x max; measured 1e-7 to 3e-7).
# A u8 code that rounded the other way on one ISA (possible for other weights) would show as ~1e-3.
#
# usage: check_aarch64.sh SOURCE_DIR WORK_DIR [AEROLITE_INFO] [OPENCV_AEROLITE_INFER] [AEROLITE_QUANTIZE]
#   AEROLITE_INFO          aerolite-info used to write fresh weights (default: built in WORK_DIR/native)
#   OPENCV_AEROLITE_INFER  optional: the default build's aerolite-infer (with OpenCV)
#   AEROLITE_QUANTIZE      optional: the default build's aerolite-quantize (the int8 runs)
# Environment:
#   AEROLITE_TEST_WEIGHTS  trained weights to use instead of calibrated random ones (slow under qemu
#                          for the full model: about a minute per 640x640 frame; 3 inferences are run)
#   AEROLITE_TEST_IMGSZ    model input size (default: 128 for the random weights, the weights' own otherwise)
#   JOBS                   build parallelism (default: nproc)
# Missing g++-aarch64-linux-gnu / qemu-user / libstb-dev / libcli11-dev are installed when running as root (or
# with passwordless sudo); otherwise the test is skipped (exit 77).
set -euo pipefail
src=$(cd "$1" && pwd)
mkdir -p "$2"
work=$(cd "$2" && pwd)
info=${3:-}
ocv_infer=${4:-}
quantize=${5:-}
PY=/usr/bin/python3
tools="$src/tests/embedded/embedded_tools.py"
t0=$SECONDS
step() { echo "== [$((SECONDS - t0)) s] $*"; }
fail() { echo "FAIL: $*"; exit 1; }

# -- 1. Tools -----------------------------------------------------------------------------------
missing=()
command -v aarch64-linux-gnu-g++ >/dev/null || missing+=(g++-aarch64-linux-gnu)
command -v qemu-aarch64 >/dev/null || missing+=(qemu-user)
[[ -f /usr/include/stb/stb_image.h ]] || missing+=(libstb-dev)
[[ -f /usr/include/CLI/CLI.hpp ]] || missing+=(libcli11-dev)
[[ -x "$PY" ]] || missing+=(python3)
if ((${#missing[@]})); then
  if command -v apt-get >/dev/null && { [[ $(id -u) -eq 0 ]] || sudo -n true 2>/dev/null; }; then
    step "installing ${missing[*]}"
    SUDO=""
    if [[ $(id -u) -ne 0 ]]; then SUDO="sudo -n"; fi
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
  else
    echo "SKIP: needs ${missing[*]} (apt-get install ${missing[*]}; scripts/setup.sh can install them)"
    exit 77
  fi
fi

# -- 2. Builds (incremental when WORK_DIR is kept) ----------------------------------------------
targets="aerolite-infer"
if [[ -z "$info" ]]; then targets="aerolite-infer aerolite-info"; fi
step "native embedded build ($work/native)"
t=$SECONDS
BUILD_DIR="$work/native" TARGETS="$targets" AEROLITE_NO_INSTALL=1 bash "$src/scripts/build-embedded.sh" native >"$work/native.log" 2>&1 ||
  { tail -40 "$work/native.log"; fail "native embedded build (log: $work/native.log)"; }
native_s=$((SECONDS - t))
step "aarch64 cross build ($work/aarch64)"
t=$SECONDS
BUILD_DIR="$work/aarch64" AEROLITE_NO_INSTALL=1 bash "$src/scripts/build-embedded.sh" aarch64 >"$work/aarch64.log" 2>&1 ||
  { tail -40 "$work/aarch64.log"; fail "aarch64 build (log: $work/aarch64.log)"; }
cross_s=$((SECONDS - t))
grep "^build-embedded: size" "$work/native.log" "$work/aarch64.log" | sed 's/^/   /'
echo "   build times: native ${native_s} s, aarch64 ${cross_s} s (JOBS=${JOBS:-$(nproc)}; incremental when $work is kept)"
N="$work/native/infer/aerolite-infer"
A="$work/aarch64/infer/aerolite-infer"
if [[ -z "$info" ]]; then info="$work/native/models/aerolite-info"; fi

# -- 3. The binaries ----------------------------------------------------------------------------
step "checking the binaries"
readelf -h "$A" | grep -q "Machine:.*AArch64" || fail "$A is not an AArch64 ELF"
if readelf -lW "$A" | grep -q "INTERP"; then fail "$A has a program interpreter: not statically linked"; fi
readelf -d "$A" 2>&1 | grep -q "no dynamic section" || fail "$A has a dynamic section: not statically linked"
readelf -d "$N" 2>&1 | grep -q "no dynamic section" || fail "$N has a dynamic section: not statically linked"
if command -v file >/dev/null; then
  desc=$(file -b "$A")
  echo "   file: $desc"
  grep -q "ARM aarch64.*statically linked" <<<"$desc" || fail "file(1) does not say static ARM aarch64"
fi
if grep -q "march=native" "$work/aarch64/compile_commands.json"; then fail "-march=native in the cross build"; fi
qemu-aarch64 "$A" --help | grep -q "minimal build (no OpenCV)" || fail "qemu-aarch64 $A --help"
# No autograd or training code (the pattern of tests/check_no_autograd.sh, on the project's own
# symbols: a static binary also holds libstdc++'s std::move_backward).
syms=$(nm -C "$N" | grep -E " (nn|aerolite)::" || true)
bad=$(grep -E "nn::Tape|nn::Var\b|nn::VarImpl|_backward|nn::Optimizer|nn::Adam|nn::SGD|ModelEMA|TrainModel|kernels::(focal_bce|ciou|dice_loss|bce_with_logits)" <<<"$syms" || true)
[[ -z "$bad" ]] || { echo "$bad" | head; fail "$N links training-only code"; }
grep -q "aerolite::InferModel::run" <<<"$syms" || fail "$N: InferModel::run not found"
echo "   $A: static AArch64 ELF, no -march=native, runs under qemu-aarch64; no autograd symbols"

# -- 4. Weights, frames, input tensor -----------------------------------------------------------
step "weights and inputs"
frames="$work/frames"
rm -rf "$frames" "$work/run"
mkdir -p "$frames" "$work/run"
min_dets=0
if [[ -n "${AEROLITE_TEST_WEIGHTS:-}" ]]; then
  w="$AEROLITE_TEST_WEIGHTS"
  [[ -f "$w" ]] || fail "AEROLITE_TEST_WEIGHTS=$w: no such file"
  imgsz=${AEROLITE_TEST_IMGSZ:-$("$PY" "$tools" imgsz "$w")}
  cp "$src/docs/images/synth/day.png" "$frames/000.png"
  crop=$imgsz
  echo "   trained weights $w at $imgsz, 1 frame"
else
  imgsz=${AEROLITE_TEST_IMGSZ:-128}
  cat >"$work/run/tiny.json" <<EOF
{"name": "aerolite-mdnet-tiny", "nc": 3, "names": ["nest", "qrcode", "house"], "width_multiple": 0.125,
 "depth_multiple": 0.33, "anchors": [[10, 13, 16, 30, 33, 23], [30, 61, 62, 45, 59, 119], [116, 90, 156, 198, 373, 326]],
 "imgsz": $imgsz, "sca": true, "ca": true, "seg": true, "dcn": true, "modulated": true}
EOF
  "$info" --config "$work/run/tiny.json" --save-init "$work/run/init.safetensors" --seed 3 >/dev/null
  # Calibrate the head on a random tensor (natively) so the detections depend on the image.
  "$PY" "$tools" zero-heads "$work/run/init.safetensors" "$work/run/zero.safetensors"
  "$PY" "$tools" tensor "$work/run/calib.safetensors" "$imgsz" 1
  "$N" --weights "$work/run/zero.safetensors" --input-tensor "$work/run/calib.safetensors" --dump-raw "$work/run/calib_raw.safetensors" --threads 1 2>/dev/null
  w="$work/run/weights.safetensors"
  "$PY" "$tools" calibrate "$work/run/zero.safetensors" "$work/run/calib_raw.safetensors" "$w"
  i=0
  for f in day touchdown distractors; do cp "$src/docs/images/synth/$f.png" "$frames/$(printf %03d $i).png"; i=$((i + 1)); done
  crop=$((imgsz * 5 / 4))  # 320x180 frames, center crop 160 -> resized to 128 (the non-integer area resize)
  min_dets=10
  echo "   fresh weights (width 0.125, seed 3) with a calibrated head at $imgsz, $i PNG frames, crop $crop"
fi
"$PY" "$tools" tensor "$work/run/x.safetensors" "$imgsz" 2

# -- 5. Runs ------------------------------------------------------------------------------------
run_both() {  # name, args...
  local name=$1
  shift
  local ta=$SECONDS
  "$N" "$@" --json-lines "$work/run/$name.native.jsonl" >"$work/run/$name.native.alerts" 2>"$work/run/$name.native.err" ||
    { cat "$work/run/$name.native.err"; fail "native $name"; }
  local tn=$((SECONDS - ta))
  ta=$SECONDS
  qemu-aarch64 "$A" "$@" --json-lines "$work/run/$name.aarch64.jsonl" >"$work/run/$name.aarch64.alerts" 2>"$work/run/$name.aarch64.err" ||
    { cat "$work/run/$name.aarch64.err"; fail "aarch64 $name"; }
  echo "   $name: native ${tn} s, qemu-aarch64 $((SECONDS - ta)) s"
}
step "running both binaries"
common=(--weights "$w" --imgsz "$imgsz" --confirm 2 --threads 1)
run_both folder "${common[@]}" --source "$frames" --crop "$crop"
# A single image, center crop larger than the frame (padding) with the 2x resize.
run_both image "${common[@]}" --source "$frames/000.png" --crop $((imgsz * 2))
ta=$SECONDS
"$N" --weights "$w" --input-tensor "$work/run/x.safetensors" --dump-raw "$work/run/raw.native.safetensors" --threads 2 2>/dev/null
qemu-aarch64 "$A" --weights "$w" --input-tensor "$work/run/x.safetensors" --dump-raw "$work/run/raw.aarch64.safetensors" --threads 2 2>/dev/null
echo "   raw outputs (2 OpenMP threads): $((SECONDS - ta)) s"
# Sources the minimal build refuses, by name.
touch "$work/run/clip.mp4"
if qemu-aarch64 "$A" --weights "$w" --source "$work/run/clip.mp4" >/dev/null 2>"$work/run/refused.err"; then fail "a video was accepted"; fi
grep -q "clip.mp4: a video file needs the OpenCV build" "$work/run/refused.err" || { cat "$work/run/refused.err"; fail "video refusal message"; }

# The int8 model of the same weights (docs/PERFORMANCE.md, "Int8 inference"), calibrated on the frames.
if [[ -n "$quantize" && -x "$quantize" ]]; then
  step "int8: quantizing and running both binaries"
  "$quantize" --weights "$w" --calib "$frames" --crop "$crop" --imgsz "$imgsz" --threads 1 \
    --out "$work/run/w.int8.safetensors" >/dev/null 2>"$work/run/quantize.err" || { cat "$work/run/quantize.err"; fail "aerolite-quantize"; }
  run_both int8 --weights "$work/run/w.int8.safetensors" --imgsz "$imgsz" --confirm 2 --threads 1 --source "$frames" --crop "$crop"
  grep -q "int8 model, .* convs on the int8 path (avx512-vnni\|avx2\|portable" "$work/run/int8.native.err" || fail "native: no int8 path"
  grep -q "int8 model, .* convs on the int8 path (portable kernel)" "$work/run/int8.aarch64.err" || fail "aarch64: not the portable int8 kernel"
  "$N" --weights "$work/run/w.int8.safetensors" --input-tensor "$work/run/x.safetensors" --dump-raw "$work/run/raw8.native.safetensors" --threads 2 2>/dev/null
  qemu-aarch64 "$A" --weights "$work/run/w.int8.safetensors" --input-tensor "$work/run/x.safetensors" --dump-raw "$work/run/raw8.aarch64.safetensors" --threads 2 2>/dev/null
  echo "   $(grep -o "int8 model.*" "$work/run/int8.native.err" | head -1) / aarch64: $(grep -o "([a-z0-9-]* kernel)" "$work/run/int8.aarch64.err" | head -1)"
fi

# -- 6. Comparisons -----------------------------------------------------------------------------
step "native vs aarch64"
ok=1
"$PY" "$tools" compare-json "$work/run/folder.native.jsonl" "$work/run/folder.aarch64.jsonl" --min-detections "$min_dets" || ok=0
"$PY" "$tools" compare-json "$work/run/image.native.jsonl" "$work/run/image.aarch64.jsonl" || ok=0
"$PY" "$tools" compare-raw "$work/run/raw.native.safetensors" "$work/run/raw.aarch64.safetensors" 1e-4 || ok=0
if [[ -n "$quantize" && -x "$quantize" ]]; then
  step "int8: native vs aarch64"
  "$PY" "$tools" compare-json "$work/run/int8.native.jsonl" "$work/run/int8.aarch64.jsonl" --min-detections "$min_dets" || ok=0
  "$PY" "$tools" compare-raw "$work/run/raw8.native.safetensors" "$work/run/raw8.aarch64.safetensors" 1e-4 || ok=0
fi
if [[ -n "$ocv_infer" && -x "$ocv_infer" ]]; then
  step "minimal (stb_image) build vs the OpenCV build ($ocv_infer)"
  "$ocv_infer" "${common[@]}" --source "$frames" --crop "$crop" --json-lines "$work/run/folder.opencv.jsonl" >/dev/null 2>&1 ||
    fail "OpenCV aerolite-infer"
  "$PY" "$tools" same-json "$work/run/folder.native.jsonl" "$work/run/folder.opencv.jsonl" || ok=0
fi
((ok)) || fail "the aarch64 binary does not reproduce the native results (files in $work/run)"
step "embedded build OK: native and aarch64 agree"
