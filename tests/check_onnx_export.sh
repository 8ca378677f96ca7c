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

[[ "$mode" == parity ]] || { echo "usage: check_onnx_export.sh parity|errors ..." >&2; exit 2; }
export_bin=$(abs "$1") infer=$(abs "$2") info=$(abs "$3") case_bin=$(abs "$4") src=$(abs "$5") work=$(abs "$6")
mkdir -p "$work" || exit 1

# node and npm (CI: a fresh Debian 12 with its registry and npm's reachable)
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
  node "$src/benchmarks/ort_bench.js" --model "$name.onnx" --verify "$name.input.safetensors" --compare "$name.ref.safetensors" \
    --tol 1e-4 --threads 1 --node-modules "$modules" "${skip[@]}" > "$name.json" 2> "$name.ort.log"
  local rc=$?
  sed "s/^/  $name: /" "$name.ort.log"
  [[ $rc == 0 ]] || fail "$name: ONNX Runtime differs from aerolite-infer (or failed): see above"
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
