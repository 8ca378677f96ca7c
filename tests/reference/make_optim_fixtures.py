#!/usr/bin/python3
"""Reference fixtures for libnn's optimisers, LR schedules, warm-up and EMA (tests/test_optim.cpp).

Run with the system interpreter (Debian's torch 1.13, numpy):
    /usr/bin/python3 tests/reference/make_optim_fixtures.py
Writes tests/reference/fixtures/optim_*.safetensors (via st_io.save).

Optimiser fixtures (one file per configuration):
    param.<i>            initial value of parameter i (float64 unless the file says float32)
    grad.<k>.<i>         gradient of parameter i fed before step k (k = 0..4); absent = grad is None
                         (the parameter is skipped by that step, as PyTorch does)
    after.<k>.<i>        parameter i after step k
  metadata: optimizer, n_params, n_steps, n_groups, group<g>.params (comma list of param indices),
            group<g>.<hyper> for every hyperparameter (JSON numbers, repr-exact), dtype.
torch.optim.* are run with foreach=False (the single-tensor path, 1.13's default).

optim_warmup: YOLOv5 train.py's warm-up / LambdaLR / accumulate loop re-implemented with numpy
    (np.interp over [0, nw]), for a fake optimiser with 3 SGD groups (group 0 = biases).
optim_ema: YOLOv5 ModelEMA.update on a float64 and a float32 tensor, with torch in-place ops.
"""
import json
import math
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import st_io  # noqa: E402

OUT = os.path.join(HERE, "fixtures")
N_STEPS = 5
SHAPES = [(3, 4), (5,), (2, 1, 3)]


def make_params_and_grads(seed, dtype, skip=()):
    """skip: set of (step, param) pairs whose grad is None."""
    g = torch.Generator().manual_seed(seed)
    params = [torch.randn(s, generator=g, dtype=torch.float64).to(dtype) for s in SHAPES]
    grads = []
    for k in range(N_STEPS):
        row = []
        for i, s in enumerate(SHAPES):
            t = torch.randn(s, generator=g, dtype=torch.float64).to(dtype)
            row.append(None if (k, i) in skip else t)
        grads.append(row)
    return params, grads


def run_optimizer(name, make_opt, groups_idx, seed=0, dtype=torch.float64, skip=(), hyper=None):
    params, grads = make_params_and_grads(seed, dtype, skip)
    tensors = {f"param.{i}": p.clone() for i, p in enumerate(params)}
    ps = [p.clone().requires_grad_(True) for p in params]
    groups = [dict(params=[ps[i] for i in idx], **h) for idx, h in zip(groups_idx, hyper)]
    opt = make_opt(groups)
    for k in range(N_STEPS):
        opt.zero_grad(set_to_none=True)
        for i, p in enumerate(ps):
            if grads[k][i] is not None:
                p.grad = grads[k][i].clone()
                tensors[f"grad.{k}.{i}"] = grads[k][i].clone()
        opt.step()
        for i, p in enumerate(ps):
            tensors[f"after.{k}.{i}"] = p.detach().clone()
    meta = {"optimizer": name, "n_params": len(ps), "n_steps": N_STEPS, "n_groups": len(groups_idx),
            "dtype": "F32" if dtype == torch.float32 else "F64", "torch": torch.__version__}
    for gi, (idx, h) in enumerate(zip(groups_idx, hyper)):
        meta[f"group{gi}.params"] = ",".join(str(i) for i in idx)
        for key, v in h.items():
            if key == "betas":
                meta[f"group{gi}.beta1"], meta[f"group{gi}.beta2"] = v
            else:
                meta[f"group{gi}.{key}"] = v
    return tensors, meta


def sgd(groups):
    return torch.optim.SGD(groups, lr=groups[0]["lr"], foreach=False)


def adam(groups):
    return torch.optim.Adam(groups, lr=groups[0]["lr"], foreach=False)


def adamw(groups):
    return torch.optim.AdamW(groups, lr=groups[0]["lr"], foreach=False)


def save(name, tensors, meta):
    path = os.path.join(OUT, f"optim_{name}.safetensors")
    st_io.save(path, tensors, meta)
    print("wrote", path, len(tensors), "tensors")


def optimizer_fixtures():
    ALL = [[0, 1, 2]]
    save("sgd", *run_optimizer("SGD", sgd, ALL, seed=1, hyper=[
        dict(lr=0.1, momentum=0.9, weight_decay=1e-2, nesterov=False)]))
    save("sgd_nesterov", *run_optimizer("SGD", sgd, ALL, seed=2, hyper=[
        dict(lr=0.1, momentum=0.9, weight_decay=1e-2, nesterov=True)]))
    save("adam", *run_optimizer("Adam", adam, ALL, seed=3, hyper=[
        dict(lr=0.01, betas=(0.937, 0.999), eps=1e-8, weight_decay=5e-4)]))
    save("adamw", *run_optimizer("AdamW", adamw, ALL, seed=4, hyper=[
        dict(lr=0.01, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.05)]))
    # float32 parameters: PyTorch computes in float with the scalars rounded to float.
    save("adam_f32", *run_optimizer("Adam", adam, ALL, seed=5, dtype=torch.float32, hyper=[
        dict(lr=0.01, betas=(0.937, 0.999), eps=1e-8, weight_decay=5e-4)]))
    save("sgd_f32", *run_optimizer("SGD", sgd, ALL, seed=6, dtype=torch.float32, hyper=[
        dict(lr=0.1, momentum=0.9, weight_decay=1e-2, nesterov=True)]))
    # Two groups with different lr / wd (YOLOv5-style: weights with decay, biases without);
    # param 2 has no gradient at steps 1 and 2 (skipped; its Adam step count lags).
    skip = {(1, 2), (2, 2)}
    save("groups_sgd", *run_optimizer("SGD", sgd, [[0, 2], [1]], seed=7, skip=skip, hyper=[
        dict(lr=0.05, momentum=0.9, weight_decay=5e-4, nesterov=True),
        dict(lr=0.2, momentum=0.8, weight_decay=0.0, nesterov=False)]))
    save("groups_adam", *run_optimizer("Adam", adam, [[0, 2], [1]], seed=8, skip=skip, hyper=[
        dict(lr=0.01, betas=(0.937, 0.999), eps=1e-8, weight_decay=5e-4),
        dict(lr=0.003, betas=(0.9, 0.99), eps=1e-6, weight_decay=0.0)]))


def warmup_fixture():
    """YOLOv5 train.py (v6/v7) warm-up loop, numpy only."""
    epochs, lrf, nb, batch_size, nbs = 10, 0.01, 30, 16, 64
    hyp = dict(warmup_epochs=3.0, warmup_bias_lr=0.1, warmup_momentum=0.8, momentum=0.937)
    lf = lambda x: ((1 - math.cos(x * math.pi / epochs)) / 2) * (lrf - 1) + 1  # one_cycle(1, lrf, epochs)
    init_lr = [0.01, 0.02, 0.005]  # group 0 = biases (YOLOv5 puts them first)
    groups = [dict(lr=l, initial_lr=l, momentum=hyp["momentum"]) for l in init_lr]
    for x in groups:  # LambdaLR construction: lr = initial_lr * lf(0)
        x["lr"] = x["initial_lr"] * lf(0)
    nw = max(round(hyp["warmup_epochs"] * nb), 100)
    accumulate = max(round(nbs / batch_size), 1)
    last_opt_step = -1
    run_epochs = 5
    lr = np.zeros((run_epochs * nb, len(groups)))
    mom = np.zeros((run_epochs * nb, len(groups)))
    acc = np.zeros(run_epochs * nb)
    stepped = np.zeros(run_epochs * nb)
    for epoch in range(run_epochs):
        for i in range(nb):
            ni = i + nb * epoch
            if ni <= nw:
                xi = [0, nw]
                accumulate = max(1, np.interp(ni, xi, [1, nbs / batch_size]).round())
                for j, x in enumerate(groups):
                    x["lr"] = np.interp(ni, xi, [hyp["warmup_bias_lr"] if j == 0 else 0.0,
                                                 x["initial_lr"] * lf(epoch)])
                    if "momentum" in x:
                        x["momentum"] = np.interp(ni, xi, [hyp["warmup_momentum"], hyp["momentum"]])
            for j, x in enumerate(groups):
                lr[ni, j] = x["lr"]
                mom[ni, j] = x["momentum"]
            acc[ni] = accumulate
            if ni - last_opt_step >= accumulate:
                stepped[ni] = 1
                last_opt_step = ni
        for x in groups:  # scheduler.step()
            x["lr"] = x["initial_lr"] * lf(epoch + 1)
    # nw = max(round(warmup_epochs * nb), 100) with Python's round-half-to-even
    cases = np.array([[3.0, 30], [3.0, 1000], [2.5, 41], [2.5, 43], [0.5, 301], [1.5, 101]], dtype=np.float64)
    nws = np.array([max(round(we * n), 100) for we, n in cases], dtype=np.float64)
    accs = np.array([[n, b, max(round(n / b), 1)] for n, b in [(64, 16), (64, 24), (64, 40), (64, 128), (64, 48), (64, 25)]],
                    dtype=np.float64)
    sched = np.array([[e, ((1 - math.cos(e * math.pi / epochs)) / 2) * (lrf - 1) + 1,
                       (1 - e / epochs) * (1.0 - lrf) + lrf] for e in range(epochs + 1)], dtype=np.float64)
    meta = dict(epochs=epochs, lrf=lrf, nb=nb, batch_size=batch_size, nbs=nbs, nw=nw, run_epochs=run_epochs,
                initial_lr=",".join(repr(v) for v in init_lr), **hyp)
    save("warmup", {"lr": lr, "momentum": mom, "accumulate": acc, "stepped": stepped,
                    "nw_cases": cases, "nw_expected": nws, "accumulate_cases": accs, "schedules": sched}, meta)


def ema_fixture():
    """YOLOv5 utils/torch_utils.py ModelEMA.update, decay 0.9999, tau 2000 (here tau=3 too)."""
    g = torch.Generator().manual_seed(9)
    out = {}
    for tag, tau in (("tau2000", 2000.0), ("tau3", 3.0)):
        decay = 0.9999
        model = {"w": torch.randn(4, 3, generator=g, dtype=torch.float64),
                 "bn.running_mean": torch.randn(6, generator=g, dtype=torch.float64).float()}
        ema = {k: v.clone() for k, v in model.items()}
        for k, v in model.items():
            out[f"{tag}.init.{k}"] = v.clone()
        updates = 0
        for u in range(5):
            cur = {k: torch.randn(v.shape, generator=g, dtype=torch.float64).to(v.dtype) for k, v in model.items()}
            updates += 1
            d = decay * (1 - math.exp(-updates / tau))
            for k, v in ema.items():
                if v.dtype.is_floating_point:
                    v *= d
                    v += (1 - d) * cur[k].detach()
            for k in model:
                out[f"{tag}.cur.{u}.{k}"] = cur[k].clone()
                out[f"{tag}.ema.{u}.{k}"] = ema[k].clone()
            out[f"{tag}.d.{u}"] = np.array(d, dtype=np.float64)
    save("ema", out, {"decay": 0.9999, "tau2000": 2000.0, "tau3": 3.0, "n_updates": 5})


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    torch.set_num_threads(1)
    optimizer_fixtures()
    warmup_fixture()
    ema_fixture()
