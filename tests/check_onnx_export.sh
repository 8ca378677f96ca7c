#!/usr/bin/env bash
# The ONNX export (aerolite-export, docs/EMBEDDED.md) against aerolite-infer:
#   check_onnx_export.sh parity EXPORT INFER INFO CASE SOURCE_DIR WORK_DIR
#   check_onnx_export.sh errors EXPORT INFO SOURCE_DIR WORK_DIR
# parity: random weights (aerolite-info --save-init, then the deformable offsets and the BatchNorms
# randomised and the BN statistics those of the input: CASE, tests/onnx_parity_case.cpp) and a synthetic
# input; the raw outputs of aerolite-infer --dump-raw and of the exported file in ONNX Runtime (onnxruntime-node through benchmarks/ort_bench.js --verify):
# every output within 1e-4 of the reference's range (max - min), float32. The default model (DCNv2, SCA,
# CA, seg) at 160x160 with the config's imgsz as the default, the same file without seg (--no-seg), and
# DCNv1 (DeformConv without a mask) at 128x128. node/npm are installed with apt-get when missing (root), and
# onnxruntime-node with npm install --ignore-scripts into WORK_DIR (benchmarks/node_modules when present);
# only where node or npm cannot be had does the test print SKIPPED and exit 77.
# errors: weights of another config, --opset 17 and 20, an unwritable --onnx path: the exit status (1
# runtime, 2 usage) and a message naming the file or the option; no file is left behind.
#   check_onnx_export.sh int8 EXPORT INFER QUANTIZE SOURCE_DIR WORK_DIR
#   check_onnx_export.sh int8-errors EXPORT QUANTIZE SOURCE_DIR WORK_DIR
# int8: the shipped model quantized by aerolite-quantize (5 calibration PNGs at 160), exported with --int8 (QDQ);
# on a real image not among them, ONNX Runtime on the QDQ file against aerolite-infer on the int8 file (the
# bound and why: below) and against the float model (the quantization error itself); the same without seg
# (--no-seg). int8-errors: a float file
# given to --int8, an int8 file without it, an --int8-deform file, an int8 file missing a table tensor: exit
# status 1, the file named, no file left behind.
set -uo pipefail
mode=$1
shift
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }
abs() { [[ "$1" == /* ]] && echo "$1" || echo "$PWD/$1"; }  # the script changes into the work folder

if [[ "$mode" == errors ]]; then
  export_bin=$(abs "$1") info=$(abs "$2") src=$(abs "$3") work=$(abs "$4")
  mkdir -p "$work" && rm -rf "$work/errors" && mkdir -p "$work/errors" && cd "$work/errors" || exit 1
  sed 's/"modulated": true/"modulated": false/' "$src/models/aerolite-mdnet.json" > v1.json
  "$info" --config v1.json --save-init v1.safetensors --seed 1 --imgsz 128 > /dev/null 2>&1 || { echo "FAIL: aerolite-info --save-init"; exit 1; }
  # run EXPECTED_STATUS PATTERN ARGS...: the status and a message matching PATTERN on stderr
  run() {
    local want=$1 pat=$2; shift 2
    "$export_bin" "$@" > out.txt 2> err.txt
    local rc=$?
    [[ $rc == "$want" ]] || fail "aerolite-export $*: exit status $rc, expected $want ($(head -2 err.txt))"
    grep -Eq -- "$pat" err.txt || fail "aerolite-export $*: the message does not match '$pat': $(head -2 err.txt)"
    [[ ! -e bad.onnx ]] || { fail "aerolite-export $*: left bad.onnx behind"; rm -f bad.onnx; }
  }
  run 1 'v1\.safetensors.*offset\.weight' --weights v1.safetensors --config "$src/models/aerolite-mdnet.json" --onnx bad.onnx
  run 2 '^aerolite-export: --opset 17: DeformConv needs opset 19' --weights v1.safetensors --onnx bad.onnx --opset 17
  run 2 '^aerolite-export: --opset 20: unknown' --weights v1.safetensors --onnx bad.onnx --opset 20
  run 2 '^aerolite-export: --imgsz 100 is not a positive multiple of 32' --weights v1.safetensors --onnx bad.onnx --imgsz 100
  run 1 'no-such-dir/m\.onnx' --weights v1.safetensors --onnx no-such-dir/m.onnx
  mkdir -p ro && touch ro/m.onnx && chmod a-w ro
  if [[ $(id -u) != 0 ]]; then  # root writes anywhere
    run 1 'ro/m\.onnx' --weights v1.safetensors --onnx ro/m.onnx
    [[ -e ro/m.onnx && ! -s ro/m.onnx ]] || fail "an unwritable --onnx: the old file is not left as it was"
  fi
  chmod u+w ro
  run 1 'no-such\.safetensors' --weights no-such.safetensors --onnx bad.onnx
  [[ $fails == 0 ]] && echo "onnx export errors: all reported as expected"
  exit $((fails > 0))
fi

# node and npm (CI: a fresh Debian 12 with its registry and npm's reachable), onnxruntime-node: sets
# $modules, or exits (77: SKIPPED where node or npm cannot be had). Uses $src and $work.
setup_ort() {
  if ! command -v node > /dev/null || ! command -v npm > /dev/null; then
    if [[ $(id -u) == 0 ]] && command -v apt-get > /dev/null; then
      echo "installing nodejs npm (apt-get)"
      { apt-get install -y nodejs npm || { apt-get update && apt-get install -y nodejs npm; }; } > "$work/apt.log" 2>&1
    fi
  fi
  if ! command -v node > /dev/null || ! command -v npm > /dev/null; then
    echo "SKIPPED: the ONNX parity test needs node and npm (apt-get install nodejs npm; not root or no apt-get here)"
    exit 77
  fi
  modules=$src/benchmarks/node_modules
  if [[ ! -d $modules/onnxruntime-node ]]; then
    modules=$work/node/node_modules
    if [[ ! -d $modules/onnxruntime-node ]]; then
      mkdir -p "$work/node" && cp "$src/benchmarks/package.json" "$work/node/"
      echo "installing onnxruntime-node into $work/node (npm install --ignore-scripts)"
      (cd "$work/node" && npm install --ignore-scripts --no-audit --no-fund) > "$work/npm.log" 2>&1 \
        || { echo "FAIL: npm install onnxruntime-node: $(tail -5 "$work/npm.log")"; exit 1; }
    fi
  fi
}

# ort NAME ONNX INPUT REF TOL [ARGS...]: ONNX Runtime on INPUT, every output within TOL of REF's range
ort() {
  local name=$1 onnx=$2 input=$3 ref=$4 tol=$5; shift 5
  node "$src/benchmarks/ort_bench.js" --model "$onnx" --verify "$input" --compare "$ref" --tol "$tol" --threads 1 \
    --node-modules "$modules" "$@" > "$name.json" 2> "$name.ort.log"
  local rc=$?
  sed "s/^/  $name: /" "$name.ort.log"
  [[ $rc == 0 ]] || fail "$name: ONNX Runtime not within $tol of $ref (or failed): see above"
}

# the shipped model quantized by aerolite-quantize on 5 calibration PNGs at 160 (extra arguments: its options)
quantize_shipped() {
  local out=$1; shift
  mkdir -p calib
  for f in day touchdown distractors fog high_altitude; do cp "$src/docs/images/synth/$f.png" calib/; done
  "$quantize" --weights "$src/models/weights/aerolite-mdnet-synth192.fp16.safetensors" --calib calib --crop 0 --imgsz 160 \
    --threads 1 --out "$out" "$@" > /dev/null 2> "$out.log" || { fail "aerolite-quantize $*: $(tail -2 "$out.log")"; return 1; }
}

if [[ "$mode" == int8-errors ]]; then
  export_bin=$(abs "$1") quantize=$(abs "$2") src=$(abs "$3") work=$(abs "$4")/int8-errors
  rm -rf "$work" && mkdir -p "$work" && cd "$work" || exit 1
  quantize_shipped w.int8.safetensors || exit 1
  quantize_shipped wd.int8.safetensors --int8-deform || exit 1
  run() {  # run PATTERN ARGS...: exit status 1, a message matching PATTERN, no file left behind
    local pat=$1; shift
    "$export_bin" "$@" --onnx bad.onnx > out.txt 2> err.txt
    local rc=$?
    [[ $rc == 1 ]] || fail "aerolite-export $*: exit status $rc, expected 1 ($(head -2 err.txt))"
    grep -Eq -- "$pat" err.txt || fail "aerolite-export $*: the message does not match '$pat': $(head -2 err.txt)"
    [[ ! -e bad.onnx ]] || { fail "aerolite-export $*: left bad.onnx behind"; rm -f bad.onnx; }
  }
  run '^aerolite-export: .*synth192\.fp16\.safetensors: a float model, not an int8 one.*--int8 exports the file aerolite-quantize writes' \
    --int8 --weights "$src/models/weights/aerolite-mdnet-synth192.fp16.safetensors"
  run '^aerolite-export: w\.int8\.safetensors: an int8 model \(aerolite-quantize\): export it with --int8' --weights w.int8.safetensors
  run '^aerolite-export: wd\.int8\.safetensors: the deformable conv .*\.weight is on the int8 path \(aerolite-quantize --int8-deform\)' \
    --int8 --weights wd.int8.safetensors
  # an int8 file whose table lacks a tensor: named with the file
  python3 - w.int8.safetensors cut.int8.safetensors <<'PY'
import json, struct, sys
b = open(sys.argv[1], "rb").read()
n = struct.unpack("<Q", b[:8])[0]
h = json.loads(b[8:8 + n])
gone = sorted(k for k in h if k.startswith("quant.") and k.endswith(".input"))[0]
del h[gone]
head = json.dumps(h).encode()
head += b" " * ((8 - len(head) % 8) % 8)
open(sys.argv[2], "wb").write(struct.pack("<Q", len(head)) + head + b[8 + n:])
PY
  run '^aerolite-export: cut\.int8\.safetensors: int8 model: tensor "quant\..*\.input" is missing' --int8 --weights cut.int8.safetensors
  [[ $fails == 0 ]] && echo "onnx export int8 errors: all reported as expected"
  exit $((fails > 0))
fi

if [[ "$mode" == int8 ]]; then
  export_bin=$(abs "$1") infer=$(abs "$2") quantize=$(abs "$3") src=$(abs "$4") work=$(abs "$5")
  mkdir -p "$work" || exit 1
  setup_ort
  mkdir -p "$work/int8" && cd "$work/int8" || exit 1
  shipped=$src/models/weights/aerolite-mdnet-synth192.fp16.safetensors
  quantize_shipped w.int8.safetensors || exit 1
  # a real image that is not among the calibration images: overcast.png's centre 160 x 160
  python3 "$src/tests/png_input.py" "$src/docs/images/synth/overcast.png" x.safetensors 160 || { fail "png_input.py"; exit 1; }
  "$infer" --weights w.int8.safetensors --input-tensor x.safetensors --dump-raw int8.ref.safetensors --threads 1 2> infer.log \
    || { fail "aerolite-infer on the int8 file: $(tail -2 infer.log)"; exit 1; }
  grep -q "int8 model, 66 convs on the int8 path" infer.log || fail "aerolite-infer did not run the int8 path: $(cat infer.log)"
  "$infer" --weights "$shipped" --input-tensor x.safetensors --dump-raw float.ref.safetensors --threads 1 2>> infer.log \
    || { fail "aerolite-infer on the float file: $(tail -2 infer.log)"; exit 1; }
  "$export_bin" --int8 --weights w.int8.safetensors --onnx qdq.onnx --imgsz 160 2> export.log \
    || { fail "aerolite-export --int8: $(tail -2 export.log)"; exit 1; }
  cat export.log
  grep -q "4 DeformConv, 66 int8 convs as QDQ" export.log || fail "aerolite-export --int8: not 66 QDQ convs and 4 float DeformConv"
  grep -aq '"format":"QDQ"' qdq.onnx || fail "qdq.onnx: no quantization metadata"
  # ONNX Runtime on the QDQ file against aerolite's int8 path, same file and input (relative to each output's range).
  # Not bit for bit: QuantizeLinear rounds x / s half to even where aerolite rounds x * (1/s) half up, and ORT runs
  # the Convs in float on the dequantized values (no QLinearConv: aerolite's int8 convs output float, there is no
  # QuantizeLinear after them to fuse) where aerolite's int32 sums are exact. A value that lands on the other side of
  # a rounding boundary changes one u8 code of the next conv's input, and the 3x3 convs of the 5x5 to 20x20 maps and
  # the attention blocks' global pooling spread such flips. Measured (2026-12-23, onnxruntime-node 1.31.1, AVX512):
  # det.* max 1.5e-3 to 2.4e-3, mean 2.5e-5 to 2.5e-4 (det.0, det.1: median below 2e-7, most values agree to float
  # rounding); seg, 13 int8 convs deeper, max 1.8e-2, mean 2.0e-3 (a portable build, -march x86-64: det max 1.3e-3
  # to 2.4e-3, mean 8.8e-6 to 1.7e-4; seg max 1.6e-2, mean 2.0e-3). The int8 quantization error itself (int8 against
  # float32, below) is max 1.8e-2 to 2.1e-2, mean 2.3e-3 (det) and 3.7e-3 (seg), so the mean bounds (1e-3 det, 3e-3
  # seg) also say ORT computes aerolite's quantized model, not something near float32 (input scales 1 % off: det mean
  # 1.9e-3 to 2.3e-3, seg 4.1e-3, fails). The det max bound has room for how the flips fall: the same model
  # quantized with --keep-float 3 measured det max up to 4.4e-3 (mean 2.5e-4 to 4.6e-4).
  ort int8 qdq.onnx x.safetensors int8.ref.safetensors 1e-2,seg=3e-2 --tol-mean 1e-3,seg=3e-3
  # against the float model (sanity: the quantized model is close to float32); measured max 1.8e-2 to 1.9e-2, mean
  # 2.3e-3 to 3.7e-3; bounds as check_int8_tools.sh allows aerolite's own int8 path (max 10 % of the range)
  ort float qdq.onnx x.safetensors float.ref.safetensors 0.1 --tol-mean 1e-2
  # --no-seg: without the 13 int8 convs only seg reads; the detection outputs as above
  "$export_bin" --int8 --weights w.int8.safetensors --onnx noseg.onnx --imgsz 160 --no-seg 2> export-noseg.log \
    || { fail "aerolite-export --int8 --no-seg: $(tail -2 export-noseg.log)"; exit 1; }
  grep -q "4 DeformConv, 53 int8 convs as QDQ" export-noseg.log || fail "--int8 --no-seg: not 53 QDQ convs: $(cat export-noseg.log)"
  ort int8-noseg noseg.onnx x.safetensors int8.ref.safetensors 1e-2 --tol-mean 1e-3 --skip seg
  [[ $fails == 0 ]] && echo "onnx export int8: ONNX Runtime on the QDQ file as aerolite's int8 path (max 1e-2 of the range, seg 3e-2; mean 1e-3, seg 3e-3) and near float32"
  exit $((fails > 0))
fi

[[ "$mode" == parity ]] || { echo "usage: check_onnx_export.sh parity|errors|int8|int8-errors ..." >&2; exit 2; }
export_bin=$(abs "$1") infer=$(abs "$2") info=$(abs "$3") case_bin=$(abs "$4") src=$(abs "$5") work=$(abs "$6")
mkdir -p "$work" || exit 1
setup_ort
cd "$work" || exit 1
# case NAME CONFIG IMGSZ [EXPORT_ARGS...]: random weights and input, aerolite-infer, export, ONNX Runtime
case_() {
  local name=$1 cfg=$2 n=$3; shift 3
  "$info" --config "$cfg" --save-init "$name.init.safetensors" --seed 2 --imgsz "$n" > /dev/null 2> "$name.log" \
    || { fail "$name: aerolite-info --save-init: $(tail -2 "$name.log")"; return; }
  "$case_bin" --weights "$name.init.safetensors" --out "$name.safetensors" --input "$name.input.safetensors" \
    --imgsz "$n" --seed 3 2>> "$name.log" || { fail "$name: onnx_parity_case: $(tail -2 "$name.log")"; return; }
  "$infer" --weights "$name.safetensors" --input-tensor "$name.input.safetensors" --dump-raw "$name.ref.safetensors" \
    --threads 1 2>> "$name.log" || { fail "$name: aerolite-infer: $(tail -2 "$name.log")"; return; }
  local onnx_args=("$@") skip=()
  [[ " $* " == *" --no-seg "* ]] && skip=(--skip seg)
  "$export_bin" --weights "$name.safetensors" --onnx "$name.onnx" "${onnx_args[@]}" 2>> "$name.log" \
    || { fail "$name: aerolite-export: $(tail -2 "$name.log")"; return; }
  tail -1 "$name.log"
  ort "$name" "$name.onnx" "$name.input.safetensors" "$name.ref.safetensors" 1e-4 "${skip[@]}"
}
sed 's/"modulated": true/"modulated": false/' "$src/models/aerolite-mdnet.json" > dcnv1.json
case_ default "$src/models/aerolite-mdnet.json" 160
[[ $fails == 0 ]] || exit 1
# what the ONNX file says about itself (metadata_props), and its outputs
for key in names strides anchors imgsz config '\["nest","qrcode","house"\]'; do
  grep -aq -- "$key" default.onnx || fail "default.onnx: no metadata $key"
done
grep -q '"det.0".*"det.1".*"det.2".*"seg"' default.json || fail "default: outputs are not det.0, det.1, det.2, seg: $(cat default.json)"
case_ noseg "$src/models/aerolite-mdnet.json" 160 --no-seg
grep -q '"seg"' noseg.json && fail "noseg: --no-seg still has the seg output"
case_ dcnv1 dcnv1.json 128 --imgsz 128
[[ $fails == 0 ]] && echo "onnx export parity: every output of every case within 1e-4 of its range"
exit $((fails > 0))
