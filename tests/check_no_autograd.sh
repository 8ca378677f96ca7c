#!/usr/bin/env bash
# The lean inference binary must not link autograd or training code (issue: lean inference).
# Fails if any symbol of the tape, Vars, backward kernels, losses or optimisers is in the binary.
set -euo pipefail
bin="$1"
[[ -x "$bin" ]] || { echo "no such binary: $bin"; exit 1; }
syms=$(nm -C "$bin")
# std::move_backward (and its helper __copy_move_backward_a1, used by std::deque) is not a backward kernel: its
# name is removed before matching, so a symbol that also names a training type still fails.
bad=$(echo "$syms" | sed -E 's/std::(__copy_)?move_backward[A-Za-z0-9_]*//g' | grep -E "nn::Tape|nn::Var\b|nn::VarImpl|_backward|nn::Optimizer|nn::Adam|nn::SGD|ModelEMA|TrainModel|kernels::(focal_bce|ciou|dice_loss|bce_with_logits)" || true)
if [[ -n "$bad" ]]; then
  echo "$bin links training-only code:"
  echo "$bad" | head -20
  exit 1
fi
# And it does contain the inference path (so the check cannot pass on an empty binary).
grep -q "aerolite::InferModel::run" <<<"$syms" || { echo "$bin: InferModel::run not found"; exit 1; }
echo "$bin: no autograd or training symbols ($(wc -l <<<"$syms") symbols checked)"
