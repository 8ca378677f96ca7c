#!/usr/bin/env bash
# The held-out-family protocol end to end at a tiny size (scripts/sim2real.sh; docs/SYNTH.md): it writes
# sim2real.json with the means, the share kept and per class box AP50 / mask IoU (aerolite-val's
# metrics.json AP50_per_class), --report prints both tables, and errors name the option or file.
#   check_sim2real.sh SOURCE_DIR BUILD_DIR
set -uo pipefail
src=$1 build=$2
work=$(mktemp -d /tmp/aerolite-sim2real.XXXXXX)
trap 'rm -rf "$work"' EXIT
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }

BUILD_DIR=$build bash "$src/scripts/sim2real.sh" --holdout nest=hangar --train 16 --val 8 --imgsz 128 --epochs 1 \
  --batch 8 --threads 1 --out "$work/run" >"$work/run.log" 2>&1 || { tail -20 "$work/run.log"; fail "sim2real.sh exited $?"; }
grep -q "^sim2real nest=hangar: " "$work/run.log" || fail "no summary line: $(tail -3 "$work/run.log")"
python3 - "$work/run" <<'PY' || fail "sim2real.json / metrics.json do not hold what they should"
import json, sys
out = sys.argv[1]
r = json.load(open(f"{out}/sim2real.json"))
ok = r["holdout"] == "nest=hangar"
for s in ("infamily", "heldout"):
    m = json.load(open(f"{out}/val_{s}/metrics.json"))
    ok &= r[s]["mAP50"] == m["mAP50"] and r[s]["mIoU"] == m["mIoU"] and r[s]["images"] == 8
    ok &= set(r[s]["IoU"]) == {"nest", "qrcode", "house"} and set(r[s]["AP50"]) <= {"nest", "qrcode", "house"}
    ok &= all(0 <= v <= 1 for v in r[s]["AP50"].values())
    ok &= r[s]["AP50"] == m["AP50_per_class"]
k = r["kept"]["mAP50"]
ok &= k is None or abs(k - r["heldout"]["mAP50"] / r["infamily"]["mAP50"]) < 1e-12
print(json.dumps(r)[:400])
sys.exit(0 if ok else 1)
PY
bash "$src/scripts/sim2real.sh" --report "$work/run" >"$work/report.md" || fail "--report exited $?"
grep -q '^| `nest=hangar` | ' "$work/report.md" || fail "--report has no row: $(cat "$work/report.md")"
[[ $(grep -c '^| `nest=hangar` | ' "$work/report.md") == 2 ]] || fail "--report lacks the per-class table: $(cat "$work/report.md")"
grep -q '| held out | nest | qrcode | house |' "$work/report.md" || fail "--report per-class header: $(cat "$work/report.md")"

# errors
bash "$src/scripts/sim2real.sh" --report "$work/none" 2>"$work/e1" && fail "--report on a missing run succeeded"
grep -q "$work/none/sim2real.json: no such file" "$work/e1" || fail "--report missing run: $(cat "$work/e1")"
BUILD_DIR=$build bash "$src/scripts/sim2real.sh" --out "$work/x" 2>"$work/e2"
[[ $? == 2 ]] || fail "no --holdout was not a usage error"
grep -q -- "--holdout KEY=VALUE is required" "$work/e2" || fail "no --holdout: $(cat "$work/e2")"
((fails == 0)) && echo "sim2real OK"
exit $((fails > 0))
