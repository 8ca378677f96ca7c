#!/usr/bin/env bash
# Ctrl-C during aerolite-train saves a resumable checkpoint (exit 130) and --resume finishes the run.
#   check_sigint.sh AEROLITE_TRAIN MAKE_TOY_DATASET
set -euo pipefail
train="$1" make="$2"
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
"$make" "$dir/data" 6 64 11
cat > "$dir/tiny.json" <<'JSON'
{"width_multiple": 0.0625, "imgsz": 64}
JSON
args=(--data "$dir/data" --cfg "$dir/tiny.json" --out "$dir/run" --epochs 20 --batch 2 --imgsz 64 --workers 1
      --set warmup_epochs=0 --set val_every=20 --no-progress)
"$train" "${args[@]}" > "$dir/log" 2>&1 &
pid=$!
# Wait until the first epoch has finished (its checkpoint exists), then interrupt mid-run (19 epochs
# remain, seconds of work, so the signal always lands while training runs).
for _ in $(seq 1 600); do
  [[ -f "$dir/run/weights/last.state.safetensors" ]] && break
  kill -0 "$pid" 2>/dev/null || { cat "$dir/log"; echo "aerolite-train ended early"; exit 1; }
  sleep 0.1
done
kill -INT "$pid"
set +e
wait "$pid"
rc=$?
set -e
cat "$dir/log"
[[ $rc -eq 130 ]] || { echo "expected exit code 130 after SIGINT, got $rc"; exit 1; }
grep -q "resumable checkpoint saved: --resume" "$dir/log" || { echo "no resume hint in the output"; exit 1; }
"$train" --resume "$dir/run" --no-progress > "$dir/log2" 2>&1 || { cat "$dir/log2"; echo "resume failed"; exit 1; }
grep -q "resuming" "$dir/log2" || { cat "$dir/log2"; echo "did not resume"; exit 1; }
epochs=$(python3 -c "import json; print(len(json.load(open('$dir/run/results.json'))['epochs']))")
[[ "$epochs" == 20 ]] || { echo "expected 20 epochs in results.json after resume, got $epochs"; exit 1; }
echo "SIGINT saved a checkpoint (exit 130) and --resume completed all 20 epochs"
