#!/usr/bin/env bash
# The int8 tools end to end (docs/PERFORMANCE.md, "Int8 inference"): aerolite-quantize on the shipped model with
# calibration PNGs writes an int8 file that aerolite-infer detects and runs (its outputs close to the float
# model's on the same input) and that aerolite-bench infer runs; the errors name the file or option.
# Calibration from video frames (a small aerolite-synth landing) too.
#   check_int8_tools.sh SOURCE_DIR AEROLITE_QUANTIZE AEROLITE_INFER AEROLITE_BENCH AEROLITE_SYNTH
set -uo pipefail
src=$1 quantize=$2 infer=$3 bench=$4 synth=$5
work=$(mktemp -d /tmp/aerolite-int8-tools.XXXXXX)
trap 'rm -rf "$work"' EXIT
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }

# the shipped model (trained: its outputs depend on the image), at 128
cp "$src/models/weights/aerolite-mdnet-synth192.fp16.safetensors" "$work/w.safetensors"
mkdir -p "$work/calib"
for f in day touchdown distractors fog high_altitude; do cp "$src/docs/images/synth/$f.png" "$work/calib/"; done

"$quantize" --weights "$work/w.safetensors" --calib "$work/calib" --crop 0 --imgsz 128 --out "$work/w.int8.safetensors" \
  >"$work/q.out" 2>"$work/q.err" || { cat "$work/q.err"; fail "aerolite-quantize exited $?"; }
grep -q "5 calibration images" "$work/q.err" || fail "aerolite-quantize did not use the 5 images: $(cat "$work/q.err")"
[[ -s "$work/w.int8.safetensors" ]] || fail "no int8 file written"
# the file: smaller than the float16 one, the int8 format in its metadata
(($(stat -c %s "$work/w.int8.safetensors") < $(stat -c %s "$work/w.safetensors"))) || fail "the int8 file is not smaller"
grep -aq '"format":"aerolite-int8-1"' "$work/w.int8.safetensors" || fail "no int8 format in the metadata"

# aerolite-infer detects it and runs it; its outputs are close to the float model's
python3 - "$work/x.safetensors" <<'EOF'
import json, struct, sys, random
random.seed(7)
n = 1 * 3 * 128 * 128
data = struct.pack("<%df" % n, *[0.5 + 0.3 * random.random() for _ in range(n)])
h = json.dumps({"input": {"dtype": "F32", "shape": [1, 3, 128, 128], "data_offsets": [0, len(data)]}}).encode()
h += b" " * ((8 - len(h) % 8) % 8)
open(sys.argv[1], "wb").write(struct.pack("<Q", len(h)) + h + data)
EOF
"$infer" --weights "$work/w.int8.safetensors" --input-tensor "$work/x.safetensors" --dump-raw "$work/q.raw" \
  2>"$work/i.err" || { cat "$work/i.err"; fail "aerolite-infer on the int8 file"; }
grep -q "int8 model, 66 convs on the int8 path" "$work/i.err" || fail "aerolite-infer did not say int8: $(cat "$work/i.err")"
"$infer" --weights "$work/w.safetensors" --input-tensor "$work/x.safetensors" --dump-raw "$work/f.raw" 2>/dev/null ||
  fail "aerolite-infer on the float file"
python3 - "$work/q.raw" "$work/f.raw" <<'EOF' || fail "int8 outputs not within 10 % of the float outputs' range"
import json, struct, sys
def load(p):
    b = open(p, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    h = json.loads(b[8:8 + n])
    out = {}
    for k, v in h.items():
        if k == "__metadata__": continue
        s, e = v["data_offsets"]
        raw = b[8 + n + s:8 + n + e]
        out[k] = struct.unpack("<%df" % (len(raw) // 4), raw)
    return out
q, f = load(sys.argv[1]), load(sys.argv[2])
ok = True
for k in f:
    rng = max(f[k]) - min(f[k])
    err = max(abs(a - b) for a, b in zip(q[k], f[k]))
    print(f"{k}: max |int8 - float| = {err:.4g}, {100 * err / rng:.2f} % of the range")
    ok &= err <= 0.1 * rng and err > 0
sys.exit(0 if ok else 1)
EOF

# aerolite-bench infer runs it and says so
"$bench" infer --weights "$work/w.int8.safetensors" --cfg "$src/models/aerolite-mdnet.json" --imgsz 128 --iters 1 --threads 1 \
  >"$work/b.out" 2>"$work/b.err" || { cat "$work/b.err"; fail "aerolite-bench infer on the int8 file"; }
grep -q '"int8":true' "$work/b.out" || fail "aerolite-bench did not run int8: $(cat "$work/b.out")"

# calibration on video frames: a folder of landing videos, --n frames spread over them
"$synth" landing --out "$work/land" --videos 1 --fps 1 --width 320 --height 180 --seed 3 --workers 1 >/dev/null 2>&1 ||
  fail "aerolite-synth landing"
"$quantize" --weights "$work/w.safetensors" --calib "$work/land" --n 10 --crop 160 --imgsz 128 --out "$work/v.int8.safetensors" \
  2>"$work/v.err" || { cat "$work/v.err"; fail "aerolite-quantize on videos"; }
grep -q "10 calibration video frames" "$work/v.err" || fail "video calibration: $(cat "$work/v.err")"
"$quantize" --weights "$work/w.safetensors" --calib "$work/land/landing_000.mp4" --n 5 --crop 160 --imgsz 128 \
  --out "$work/v1.int8.safetensors" 2>"$work/v1.err" || { cat "$work/v1.err"; fail "aerolite-quantize on a video"; }
grep -q "5 calibration video frames" "$work/v1.err" || fail "one video: $(cat "$work/v1.err")"

# --keep-float 3: the sensitivity pass leaves the 3 most sensitive convs float; the file says which
"$quantize" --weights "$work/w.safetensors" --calib "$work/calib" --crop 0 --imgsz 128 --keep-float 3 \
  --out "$work/k.int8.safetensors" 2>"$work/k.err" || { cat "$work/k.err"; fail "aerolite-quantize --keep-float 3"; }
[[ $(grep -c "^  float: " "$work/k.err") == 3 ]] || fail "--keep-float 3 did not list 3 float convs: $(cat "$work/k.err")"
grep -q "63 int8 convs" "$work/k.err" || fail "--keep-float 3 did not write 63 int8 convs: $(cat "$work/k.err")"
python3 - "$work/k.int8.safetensors" "$work/k.err" <<'EOF' || fail "the metadata's kept_float is not the 3 convs listed"
import json, struct, sys
b = open(sys.argv[1], "rb").read()
q = json.loads(json.loads(b[8:8 + struct.unpack("<Q", b[:8])[0]])["__metadata__"]["quantization"])
listed = [l.split()[1] for l in open(sys.argv[2]) if l.startswith("  float: ")]
print("kept_float", q.get("kept_float"), "listed", listed)
sys.exit(0 if q.get("kept_float") == listed and len(listed) == 3 and q["int8_convs"] == 63 else 1)
EOF
"$infer" --weights "$work/k.int8.safetensors" --input-tensor "$work/x.safetensors" --dump-raw "$work/k.raw" 2>"$work/ki.err" ||
  fail "aerolite-infer on the --keep-float file"
grep -q "int8 model, 63 convs on the int8 path" "$work/ki.err" || fail "--keep-float file: $(cat "$work/ki.err")"
"$quantize" --weights "$work/w.safetensors" --calib "$work/calib" --crop 0 --imgsz 128 --keep-float 66 \
  --out "$work/k2.int8.safetensors" 2>"$work/e4" && fail "--keep-float 66 (every conv) was accepted"
grep -q -- "--keep-float 66: the model has only 66 int8 convs" "$work/e4" || fail "--keep-float 66: $(cat "$work/e4")"

# errors name the file or option
"$quantize" --weights "$work/w.int8.safetensors" --calib "$work/calib" --out "$work/again.safetensors" 2>"$work/e1" &&
  fail "an int8 file was quantized again"
grep -q "w.int8.safetensors: is an int8 model already" "$work/e1" || fail "re-quantizing: $(cat "$work/e1")"
"$quantize" --weights "$work/w.safetensors" --calib "$work/none" --out "$work/x2.safetensors" 2>"$work/e2" &&
  fail "a missing calibration folder was accepted"
grep -q -- "--calib $work/none: not a folder" "$work/e2" || fail "missing --calib: $(cat "$work/e2")"
"$quantize" --weights "$work/w.safetensors" --calib "$work/calib" --method entropy --out "$work/x3.safetensors" 2>"$work/e3"
[[ $? == 2 ]] || fail "--method entropy was not a usage error"
grep -q -- "--method" "$work/e3" || fail "--method entropy: $(cat "$work/e3")"
[[ ! -e "$work/x2.safetensors" && ! -e "$work/x3.safetensors" && ! -e "$work/k2.int8.safetensors" ]] || fail "a failed run left a file"
((fails == 0)) && echo "int8 tools OK"
exit $((fails > 0))
