#!/usr/bin/env bash
# Data-parallel training under mpirun (docs/TRAINING.md "Training on several machines"), on a toy dataset;
# or the same checks for the two ranks as two replicas in one process (--replicas 2, LAUNCHER "replicas").
#   check_mpi_train.sh MODE AEROLITE_TRAIN MAKE_TOY_DATASET MPIEXEC|replicas
# MODE:
#   per-rank-bn  2 ranks x 2 images (per-rank BN) = 1 process accumulating the same two micro-batches of 2
#   sync-bn      2 ranks x 2 images (synchronized BN) = 1 process on the global batch of 4
#   resume       2 ranks interrupted (SIGINT to mpirun) and resumed under mpirun = 2 ranks uninterrupted, bit for bit
#   rank-fails   a rank that fails (an image it cannot decode) stops the job with its message; the last
#                checkpoint stays good (the run resumes from it)
#   rank-killed  a rank killed by a signal stops the job (mpirun names it); the last checkpoint resumes
#                (mpirun only: a replica is a thread, which no signal kills alone)
#   nan          a non-finite loss stops every rank (exit 3) and writes no checkpoint after it
set -euo pipefail
mode="$1" train="$2" make="$3" launcher="$4"
here=$(cd "$(dirname "$0")" && pwd)
dir=$(mktemp -d /tmp/mpi-check.XXXXXX)
pid=""  # a background mpirun (start_run): stopped on the way out, whatever happened
cleanup() {
  if [[ -n "$pid" ]] && kill -0 "$pid" 2>/dev/null; then kill -TERM "$pid"; wait "$pid" 2>/dev/null || true; fi
  rm -rf "$dir"
}
trap cleanup EXIT
# mpirun refuses root unless told (CI runs as root); --oversubscribe: 2 ranks on a machine with fewer
# free slots than that. One thread a rank, as the processes share the cores.
if [[ $(id -u) -eq 0 ]]; then export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1; fi
mpi=("$launcher" --oversubscribe -np 2)
one=("$train" --threads 1)  # one process
if [[ "$launcher" == replicas ]]; then
  two=("$train" --threads 2 --replicas 2)  # 2 ranks: replicas of 1 thread each in one process
  two_resume=("$train")                    # (--resume keeps the run's replicas, a hyperparameter)
  [[ "$mode" != rank-killed ]] || { echo "rank-killed is for mpirun ranks (processes)"; exit 2; }
else
  two=("${mpi[@]}" "$train" --threads 1)
  two_resume=("${mpi[@]}" "$train")
fi
"$make" "$dir/data" 8 64 11
cat > "$dir/tiny.json" <<'JSON'
{"width_multiple": 0.0625, "imgsz": 64}
JSON
common=(--data "$dir/data" --cfg "$dir/tiny.json" --imgsz 64 --workers 1 --set warmup_epochs=0 --no-progress)
compare() {  # compare RUN_A RUN_B WHAT TOL [options]: tests/mpi/compare_weights.py on their checkpoints
  python3 "$here/compare_weights.py" "$1/weights/last.state.safetensors" "$2/weights/last.state.safetensors" "${@:3}"
}
fail() { echo "FAIL: $*"; exit 1; }
run() {  # run LOG CMD...: the command's output in LOG (shown on failure)
  local log="$1"; shift
  "$@" > "$log" 2>&1 || { cat "$log"; fail "$* exited $?"; }
}
# Both ranks print the hash of all they hold (weights, BN buffers, EMA, optimiser state) at the end.
same_rank_hashes() {
  local n
  n=$(grep -c "final state hash" "$1" || true)
  [[ $n -eq 2 ]] || { cat "$1"; fail "expected a final state hash line from each of the 2 ranks, got $n"; }
  [[ $(grep "final state hash" "$1" | awk '{print $NF}' | sort -u | wc -l) -eq 1 ]] || { cat "$1"; fail "the ranks hold different weights"; }
  echo "both ranks hold identical weights: $(grep -m1 "final state hash" "$1")"
}
# Starts a 2-rank run of 40 epochs in the background (mpirun's pid in $pid) and waits for its first checkpoint:
# 39 epochs remain then, so a signal sent next lands while it trains.
start_run() {
  local out="$1"; shift
  "${two[@]}" "${common[@]}" --out "$out" --epochs 40 "$@" > "$out.log" 2>&1 &
  pid=$!
  for _ in $(seq 1 600); do
    [[ -f "$out/weights/last.state.safetensors" ]] && return 0
    kill -0 "$pid" 2>/dev/null || { cat "$out.log"; fail "the run ended before its first checkpoint"; }
    sleep 0.1
  done
  fail "no checkpoint after 60 s"
}
# The same run interrupted: SIGINT to mpirun, which forwards it to the ranks.
interrupted_run() {
  local out="$1"
  start_run "$@"
  kill -INT "$pid"
  wait "$pid" || true
  grep -q "resumable checkpoint saved: --resume" "$out.log" || { cat "$out.log"; fail "no resumable checkpoint after SIGINT"; }
}

# Tolerances. The runs compared compute the same sums in another order (an allreduce of per-rank gradients
# against one process accumulating them; synchronized BN statistics summed over ranks against one sum over
# the batch; a convolution's weight gradient as two GEMMs over 2 images against one over 4), and float32 sums
# in another order differ in their last bits (6e-8 relative per rounding).
# - Gradients and BN statistics: 1e-5 of each tensor's largest value. Rounding of the order of 1e-7 per term,
#   over the few hundred terms of a sum that do not cancel, stays of the order of 1e-6 (measured: 1.3e-6 at
#   worst); 1e-5 leaves a margin of 8 and is 1e5 times below the control (per-rank BN: differences of O(1)).
# - Weights after K optimizer steps: 1e-3 of LR x K. An Adam step moves a weight by LR x m/sqrt(v), a ratio
#   of gradient moments, so a relative error d in a gradient component changes its step by about d x LR.
#   Components down to 1e-3 of their tensor's largest gradient carry relative errors of at most about
#   1e-6 / 1e-3 = 1e-3 (above). Smaller ones may deviate more in principle (Adam normalises every component,
#   so a tiny gradient still moves its weight by up to LR): for them the bound is the measurement, 1.6e-4 of
#   LR x K with synchronized BN (a margin of 6), 0 with per-rank BN (there each gradient is the same two-term
#   sum in another order, which is exact). Relative to the weights themselves there is no fixed bound (the
#   deformable offsets start at 0). Control: about 1.5 of LR x K, 1500 times the tolerance.
TOL_GRAD=1e-5
TOL_STEP=1e-3
LR=0.001  # the recipe's lr0 (train/hyp.scratch.json); 8 images, global batch 4, nbs 4, 2 epochs: 4 steps
steps=(--lr "$LR" --steps 4)
case "$mode" in
  per-rank-bn)
    # Buckets of 64 KB: the toy model's 0.57 MB of gradients go through the allreduce in several.
    run "$dir/a.log" "${two[@]}" "${common[@]}" --out "$dir/a" --epochs 2 --batch 4 --set nbs=4 --set bucket_mb=0.0625
    same_rank_hashes "$dir/a.log"
    grep -qE "allreduce: .* \(2 steps, ([2-9]|[1-9][0-9]+) buckets" "$dir/a.log" || { cat "$dir/a.log"; fail "expected several buckets"; }
    # One process, batches of 2 accumulated two at a time (nbs 4): batch 2k and 2k+1 of the epoch order are
    # the slices of ranks 0 and 1 of global batch k, so it sees the same images in the same BN groups.
    run "$dir/b.log" "${one[@]}" "${common[@]}" --out "$dir/b" --epochs 2 --batch 2 --set nbs=4
    compare "$dir/a" "$dir/b" params "$TOL_STEP" "${steps[@]}" || fail "2 ranks differ from 1 process accumulating their micro-batches"
    # Control: one process on the whole batch of 4 normalizes other groups and must differ.
    run "$dir/c.log" "${one[@]}" "${common[@]}" --out "$dir/c" --epochs 2 --batch 4 --set nbs=4
    compare "$dir/a" "$dir/c" params "$TOL_STEP" "${steps[@]}" --expect-differ || fail "the comparison cannot tell BN groups apart"
    ;;
  sync-bn)
    # Loss terms that are sums over images (objectness only): the box, class and segmentation terms are
    # means over each micro-batch's targets and pixels, which no split of a batch reproduces.
    loss=(--set box=0 --set cls=0 --set lambda_seg=0)
    sync=(--set sync_bn=true)
    # 1. The first global batch's gradient, before any step (nbs 8: it is still pending in the checkpoint),
    #    and the BN running statistics of its forward pass.
    first=("${common[@]}" "${loss[@]}" --epochs 1 --max-batches 1 --batch 4 --set nbs=8)
    run "$dir/g2.log" "${two[@]}" "${first[@]}" "${sync[@]}" --out "$dir/g2"
    run "$dir/g1.log" "${one[@]}" "${first[@]}" --out "$dir/g1"
    compare "$dir/g2" "$dir/g1" grads "$TOL_GRAD" || fail "the synchronized-BN gradient differs from 1 process's"
    compare "$dir/g2" "$dir/g1" model "$TOL_GRAD" || fail "the synchronized-BN running statistics differ from 1 process's"
    run "$dir/g3.log" "${two[@]}" "${first[@]}" --out "$dir/g3"
    compare "$dir/g3" "$dir/g1" grads "$TOL_GRAD" --expect-differ || fail "per-rank BN gave the global batch's gradient"
    # 2. The weights after 4 steps.
    run "$dir/a.log" "${two[@]}" "${common[@]}" "${loss[@]}" "${sync[@]}" --out "$dir/a" --epochs 2 --batch 4 --set nbs=4
    same_rank_hashes "$dir/a.log"
    grep -q "synchronized BN" "$dir/a.log" || fail "the run did not use synchronized BN"
    run "$dir/b.log" "${one[@]}" "${common[@]}" "${loss[@]}" --out "$dir/b" --epochs 2 --batch 4 --set nbs=4
    compare "$dir/a" "$dir/b" params "$TOL_STEP" "${steps[@]}" || fail "2 ranks with synchronized BN differ from 1 process on the global batch"
    run "$dir/c.log" "${two[@]}" "${common[@]}" "${loss[@]}" --out "$dir/c" --epochs 2 --batch 4 --set nbs=4
    compare "$dir/a" "$dir/c" params "$TOL_STEP" "${steps[@]}" --expect-differ || fail "synchronized BN made no difference"
    ;;
  resume)
    # nbs 12 over global batches of 4: an optimizer step every 3 batches, 2 batches an epoch, so 2 in 3 epoch-end
    # checkpoints and 2 in 3 interrupts fall inside a step, with each rank's accumulated gradient in the checkpoint.
    run "$dir/a.log" "${two[@]}" "${common[@]}" --out "$dir/a" --epochs 40 --batch 4 --set nbs=12 --set val_every=20
    interrupted_run "$dir/b" --batch 4 --set nbs=12 --set val_every=20
    python3 -c "import sys; sys.path.insert(0, sys.argv[1]); from embedded_tools import St
print('pending gradients in the checkpoint:', sum(n.startswith('grad.') for n in St(sys.argv[2]).names()))" \
      "$here/../embedded" "$dir/b/weights/last.state.safetensors"
    cp -r "$dir/b" "$dir/one"  # the same checkpoint, continued by one process below
    run "$dir/b2.log" "${two_resume[@]}" --resume "$dir/b" --no-progress
    grep -q "resuming" "$dir/b2.log" || { cat "$dir/b2.log"; fail "did not resume"; }
    same_rank_hashes "$dir/b2.log"
    compare "$dir/a" "$dir/b" model 0 || fail "the resumed run differs from the uninterrupted one"
    [[ $(grep -m1 "final state hash" "$dir/a.log" | awk '{print $NF}') == $(grep -m1 "final state hash" "$dir/b2.log" | awk '{print $NF}') ]] ||
      fail "the resumed run's state (optimiser, EMA included) differs from the uninterrupted run's"
    epochs=$(python3 -c "import json; print(len(json.load(open('$dir/b/results.json'))['epochs']))")
    [[ "$epochs" == 40 ]] || fail "expected 40 epochs in results.json after resume, got $epochs"
    echo "interrupted and resumed as 2 ranks ($launcher): the same weights, BN buffers, EMA and optimiser state, bit for bit"
    # Another number of processes may continue it: the ranks' pending gradients as their sum (not bit for bit,
    # and one process normalizes batches of 4 where the ranks normalized 2 + 2: only that it runs is checked).
    if [[ "$launcher" != replicas ]]; then
      run "$dir/one.log" "$train" --resume "$dir/one" --no-progress
      grep -q "written by 2 rank(s), this run has 1" "$dir/one.log" && grep -q "done: 40 epochs" "$dir/one.log" ||
        { cat "$dir/one.log"; fail "one process did not continue the 2-rank checkpoint"; }
    fi
    ;;
  rank-fails)
    # No mosaic: a sample reads its own image only, so exactly one rank meets the broken image.
    interrupted_run "$dir/b" --batch 4 --set nbs=4 --set mosaic=0
    bad=$(ls "$dir/data/images/train" | head -1)
    cp "$dir/data/images/train/$bad" "$dir/good.png"
    # The PNG signature and IHDR stay (the dataset loads), the pixels go: decoding fails during training.
    head -c 33 "$dir/good.png" > "$dir/data/images/train/$bad"
    set +e
    timeout 300 "${two_resume[@]}" --resume "$dir/b" --no-progress > "$dir/f.log" 2>&1
    rc=$?
    set -e
    cat "$dir/f.log"
    [[ $rc -ne 0 ]] || fail "the job succeeded with a broken image"
    [[ $rc -ne 124 ]] || fail "the job hung: the other rank was not stopped"
    n=$(grep -cE "^aerolite-train: rank [01] of 2: .*$bad" "$dir/f.log" || true)
    [[ $n -eq 1 ]] || fail "expected the failing rank's message naming $bad once, got $n"
    # The last good checkpoint is intact: with the image repaired, the run resumes from it and finishes.
    cp "$dir/good.png" "$dir/data/images/train/$bad"
    run "$dir/r.log" "${two_resume[@]}" --resume "$dir/b" --no-progress
    grep -q "resuming" "$dir/r.log" && grep -q "done: 40 epochs" "$dir/r.log" || { cat "$dir/r.log"; fail "no resume after the failure"; }
    echo "one rank failed: the job stopped (exit $rc) with its message, and its last checkpoint resumed to the end"
    ;;
  rank-killed)
    # A rank dies of a signal (SIGKILL: no handler runs): mpirun stops the other and names the rank.
    start_run "$dir/k" --batch 4 --set nbs=4
    # One of mpirun's children, i.e. a rank (from /proc: procps may be missing on a minimal machine).
    victim=$(for p in /proc/[0-9]*; do
      if [[ $(awk '/^PPid:/ {print $2}' "$p/status" 2>/dev/null) == "$pid" ]]; then echo "${p#/proc/}"; fi
    done | tail -1)
    [[ -n "$victim" ]] || fail "no rank process under mpirun $pid"
    kill -KILL $victim
    for _ in $(seq 1 1200); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$pid" 2>/dev/null && { kill -KILL "$pid"; fail "the job hung after a rank was killed"; }
    set +e
    wait "$pid"
    rc=$?
    set -e
    grep -vE "^(epoch|  allreduce)" "$dir/k.log"
    [[ $rc -ne 0 ]] || fail "the job succeeded with a killed rank"
    grep -qE "process rank [01] .*exited on signal 9" "$dir/k.log" || fail "mpirun did not name the killed rank"
    run "$dir/r.log" "${two_resume[@]}" --resume "$dir/k" --no-progress
    grep -q "done: 40 epochs" "$dir/r.log" || { cat "$dir/r.log"; fail "no resume after the killed rank"; }
    echo "a killed rank stopped the job (exit $rc), and its last checkpoint resumed to the end"
    ;;
  nan)
    set +e
    timeout 300 "${two[@]}" "${common[@]}" --out "$dir/n" --epochs 3 --batch 4 --set nbs=4 --set lr0=1e30 > "$dir/n.log" 2>&1
    rc=$?
    set -e
    cat "$dir/n.log"
    [[ $rc -eq 3 ]] || fail "expected exit status 3 (non-finite loss) from the job, got $rc"
    [[ $(grep -c "non-finite loss" "$dir/n.log") -eq 1 ]] || fail "expected one non-finite loss message (rank 0's)"
    [[ ! -f "$dir/n/weights/last.state.safetensors" ]] || fail "a checkpoint was written after the non-finite loss"
    echo "a non-finite loss stopped both ranks (exit 3) before any checkpoint"
    ;;
  *) echo "unknown mode $mode"; exit 2 ;;
esac
echo "PASS: $mode"
