#!/usr/bin/env bash
# Trains the 8 SCA/CA/SEG combinations of the paper's ablation table and writes it as Markdown and CSV.
#   scripts/ablate.sh --data DATA [--cfg models/aerolite-mdnet.json] [--out runs/ablate] [aerolite-train options...]
# Every extra option goes to each aerolite-train run (e.g. --epochs 50 --imgsz 320 --batch 8).
# Following the paper, with the segmentation branch on, P/R/F1/mAP50:95 come from the segmentation
# masks; without it, from the boxes. A run that already finished is not trained again.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="" CFG="models/aerolite-mdnet.json" OUT="runs/ablate" BUILD="${BUILD_DIR:-build}"
EXTRA=()
while (($#)); do
  case "$1" in
    --data) DATA="$2"; shift 2 ;;
    --cfg) CFG="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    -h|--help) sed -n 2,7p "$0"; exit 0 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done
[[ -n "$DATA" ]] || { echo "ablate.sh: --data is required" >&2; exit 2; }
TRAIN="$BUILD/train/aerolite-train"
[[ -x "$TRAIN" ]] || { echo "ablate.sh: $TRAIN not built (run scripts/test.sh or cmake --build $BUILD)" >&2; exit 2; }
mkdir -p "$OUT"
for sca in true false; do for ca in true false; do for seg in true false; do
  tag="sca$([[ $sca == true ]] && echo 1 || echo 0)_ca$([[ $ca == true ]] && echo 1 || echo 0)_seg$([[ $seg == true ]] && echo 1 || echo 0)"
  run="$OUT/$tag"
  if [[ -f "$run/results.json" && -f "$run/weights/best.safetensors" && ! -f "$run/weights/last.state.safetensors.partial" ]] &&
     python3 -c "import json,sys; r=json.load(open('$run/results.json'))['epochs']; h=json.load(open('$run/hyp.json')); sys.exit(0 if r and r[-1]['epoch']==h['epochs'] else 1)"; then
    echo "== $tag: done already"; continue
  fi
  python3 - "$CFG" "$OUT/$tag.json" "$sca" "$ca" "$seg" <<'PY'
import json, sys
c = json.load(open(sys.argv[1]))
c["sca"], c["ca"], c["seg"] = (v == "true" for v in sys.argv[3:6])
json.dump(c, open(sys.argv[2], "w"), indent=2)
PY
  echo "== $tag"
  if [[ -f "$run/weights/last.state.safetensors" ]]; then
    "$TRAIN" --resume "$run"
  else
    "$TRAIN" --data "$DATA" --cfg "$OUT/$tag.json" --out "$run" "${EXTRA[@]}"
  fi
done; done; done
python3 - "$OUT" <<'PY'
import json, os, sys
out = sys.argv[1]
rows = []
for sca in (1, 0):
    for ca in (1, 0):
        for seg in (1, 0):
            tag = f"sca{sca}_ca{ca}_seg{seg}"
            r = json.load(open(os.path.join(out, tag, "results.json")))["epochs"]
            best = max((e for e in r if e["fitness"] is not None), key=lambda e: e["fitness"])
            k = "mask_" if seg else ""
            src = "masks" if seg else "boxes"
            p, rr, f1 = best[k + "P"], best[k + "R"], best[k + "F1"]
            rows.append((sca, ca, seg, p, rr, f1, best[k + "mAP50-95"], src, best["epoch"]))
md = ["| SCA | CA | SEG | P | R | F1 | mAP50:95 | mAP from | best epoch |", "|---|---|---|---:|---:|---:|---:|---|---:|"]
csv = ["sca,ca,seg,P,R,F1,mAP50-95,map_from,best_epoch"]
for sca, ca, seg, p, r, f1, m, src, ep in rows:
    mark = lambda v: "✓" if v else "✗"
    md.append(f"| {mark(sca)} | {mark(ca)} | {mark(seg)} | {100*p:.1f} | {100*r:.1f} | {100*f1:.1f} | {100*m:.1f} | {src} | {ep} |")
    csv.append(f"{sca},{ca},{seg},{p:.4f},{r:.4f},{f1:.4f},{m:.4f},{src},{ep}")
open(os.path.join(out, "ablation.md"), "w").write("\n".join(md) + "\n")
open(os.path.join(out, "ablation.csv"), "w").write("\n".join(csv) + "\n")
print("\n".join(md))
print(f"\nwrote {out}/ablation.md and {out}/ablation.csv")
PY
