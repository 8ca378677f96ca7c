#!/usr/bin/env bash
# The ablation script end to end at a tiny size (scripts/ablate.sh, docs/TRAINING.md "Ablations"): two variants
# x two seeds train, the table has one row per variant with the runs' mean and spread and the paper's figures,
# the CSV one line per run, finished runs are not trained again, and bad options are refused by name.
#   check_ablate.sh SOURCE_DIR BUILD_DIR MAKE_TOY_DATASET
set -uo pipefail
src=$1 build=$2 make=$3
work=$(mktemp -d /tmp/aerolite-ablate.XXXXXX)
trap 'rm -rf "$work"' EXIT
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }
"$make" "$work/data" 8 64 5 >/dev/null
echo '{"width_multiple": 0.0625, "imgsz": 64}' > "$work/tiny.json"
args=(--data "$work/data" --cfg "$work/tiny.json" --out "$work/abl" --variants full,baseline --seeds 0,1
      --epochs 1 --imgsz 64 --batch 4 --workers 1 --threads 1 --no-progress)
BUILD_DIR=$build bash "$src/scripts/ablate.sh" "${args[@]}" > "$work/a.log" 2>&1 || { tail -20 "$work/a.log"; fail "ablate.sh exited $?"; }
for r in sca1_ca1_seg1_s0 sca1_ca1_seg1_s1 sca0_ca0_seg0_s0 sca0_ca0_seg0_s1; do
  [[ -f "$work/abl/$r/results.json" ]] || fail "no run $r"
done
python3 - "$work/abl" <<'PY' || fail "ablation.md / ablation.csv do not hold what they should"
import json, sys
out = sys.argv[1]
md = open(f"{out}/ablation.md").read().splitlines()
rows = [l for l in md if l.startswith("| ✓") or l.startswith("| ✗")]
ok = len(rows) == 2
full = next(l for l in rows if l.startswith("| ✓ | ✓ | ✓"))
base = next(l for l in rows if l.startswith("| ✗ | ✗ | ✗"))
ok &= "95.6 / 98.4 / 97.0 / 89.7" in full and "85.1 / 80.6 / 82.7 / 70.4" in base  # the paper's rows beside
ok &= "| 2 |" in full and "| masks |" in full and "| boxes |" in base
csv = open(f"{out}/ablation.csv").read().splitlines()
ok &= len(csv) == 5 and csv[0].startswith("sca,ca,seg,seed,")
# the mean of the two seeds' mask P is the table's
p = [float(l.split(",")[4]) for l in csv[1:] if l.startswith("1,1,1,")]
r0 = json.load(open(f"{out}/sca1_ca1_seg1_s0/results.json"))["epochs"][-1]["mask_P"]
ok &= len(p) == 2 and abs(p[0] - r0) < 1e-4
ok &= f"| {100 * sum(p) / 2:.1f} (" in full
print("\n".join(md))
sys.exit(0 if ok else 1)
PY
# the table's arithmetic on runs of known figures: the best epoch by fitness, masks with SEG and boxes without,
# the mean and min-max over seeds
python3 - "$work/fake" "$src/scripts/ablation_table.py" <<'PY' || fail "ablation_table.py on known figures"
import json, os, subprocess, sys
out, table = sys.argv[1], sys.argv[2]
def run(name, epochs):
    os.makedirs(f"{out}/{name}", exist_ok=True)
    json.dump({"epochs": epochs}, open(f"{out}/{name}/results.json", "w"))
e = lambda ep, fit, p, mp: {"epoch": ep, "fitness": fit, "P": p, "R": 0.5, "F1": 0.5, "mAP50-95": 0.3,
                            "mask_P": mp, "mask_R": 0.6, "mask_F1": 0.6, "mask_mAP50-95": 0.4}
run("sca1_ca1_seg1_s0", [e(1, 0.1, 0.9, 0.20), e(2, 0.3, 0.9, 0.40), e(3, 0.2, 0.9, 0.99)])  # best: epoch 2
run("sca1_ca1_seg1_s1", [e(1, 0.5, 0.9, 0.60)])
run("sca0_ca0_seg0_s0", [e(1, 0.2, 0.70, 0.1), e(2, None, 0.1, 0.1)])  # an epoch without validation
r = subprocess.run([sys.executable, table, out, "sca1_ca1_seg1_s0", "sca1_ca1_seg1_s1",
                    "sca0_ca0_seg0_s0"], capture_output=True, text=True)
md = open(f"{out}/ablation.md").read()
ok = r.returncode == 0
ok &= "| ✓ | ✓ | ✓ | 2 | 50.0 (40.0-60.0) | 60.0 (60.0-60.0) | 60.0 (60.0-60.0) | 40.0 (40.0-40.0) | masks | 2, 1 |" in md
ok &= "| ✗ | ✗ | ✗ | 1 | 70.0 | 50.0 | 50.0 | 30.0 | boxes | 1 |" in md
bad = subprocess.run([sys.executable, table, out, "full_s0"], capture_output=True, text=True)
ok &= bad.returncode != 0 and "full_s0" in bad.stderr
print(md)
sys.exit(0 if ok else 1)
PY
# a second call trains nothing again
BUILD_DIR=$build bash "$src/scripts/ablate.sh" "${args[@]}" > "$work/b.log" 2>&1 || fail "second ablate.sh exited $?"
[[ $(grep -c "done already" "$work/b.log") -eq 4 ]] || fail "the finished runs were not skipped: $(grep '^==' "$work/b.log")"
# refusals name the option
out=$(BUILD_DIR=$build bash "$src/scripts/ablate.sh" --data "$work/data" --variants full,sca2 2>&1); rc=$?
[[ $rc -eq 2 && "$out" == *"--variants"*"sca2"* ]] || fail "an unknown variant: exit $rc, '$out'"
out=$(BUILD_DIR=$build bash "$src/scripts/ablate.sh" --data "$work/data" --seeds 0,x 2>&1); rc=$?
[[ $rc -eq 2 && "$out" == *"--seeds"*"x"* ]] || fail "a bad seed: exit $rc, '$out'"
[[ $fails -eq 0 ]] && echo "PASS" || exit 1
