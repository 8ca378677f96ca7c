#!/usr/bin/python3
"""PyTorch peer of the whole-model benchmark (benchmarks/run_model.sh): the PyTorch reference of
AeroLite-MDNet (tests/reference/aerolite_mdnet.py) with the same weights, input size, batch and
thread count as build-bench/benchmarks/aerolite-bench, and the same JSON line.

    /usr/bin/python3 benchmarks/model_torch.py --task infer --weights W.safetensors --imgsz 640 --batch 1 --threads 2 --iters 5
    /usr/bin/python3 benchmarks/model_torch.py --task train --weights W.safetensors --imgsz 320 --batch 8 --threads 2 --iters 5

infer: eval mode under torch.no_grad(); it times the eager model and a traced, frozen
(torch.jit.freeze + torch.jit.optimize_for_inference) one and reports the faster in "mode" (both
times are in "eager_ms" / "frozen_ms"; --mode eager|frozen times one only).
train: train mode, forward, full loss (YOLOv5 ComputeLoss port of tests/reference/make_loss_fixtures.py
plus the segmentation loss 0.5*Dice + 0.25*wBCE + 0.25*focal, total = L_det + L_seg * batch as in
SPEC section 2), backward, Adam(lr 1e-3, betas (0.937, 0.999)) step. Fixed targets: 3 boxes per image
and the matching rectangular class masks.

Timing: median of --iters iterations after --warmup warm-up iterations. peak_rss_mb is the process's
peak resident set (getrusage), so run one task per process. Needs Debian's interpreter (/usr/bin/python3:
torch 1.13, torchvision 0.14).
"""
import argparse
import json
import os
import resource
import statistics
import sys
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
REF = os.path.join(REPO, "tests", "reference")
sys.path.insert(0, REF)
import aerolite_mdnet as ref  # noqa: E402
import st_io  # noqa: E402


def load_model(weights, cfg_path=None):
    """AeroLiteMDNet with the weights of a safetensors file (float32 or float16 storage).

    The config is --cfg when given, else the file's "config" metadata, else models/aerolite-mdnet.json.
    Loading is strict: every state_dict tensor (except BN num_batches_tracked, which AeroLite does not
    store) must be in the file with the same shape, and the file must hold nothing else."""
    tensors, meta = st_io.load(weights)
    if cfg_path:
        cfg = ref.load_config(cfg_path)
    elif "config" in meta:
        cfg = json.loads(meta["config"])
    else:
        cfg = ref.load_config()
    model = ref.AeroLiteMDNet(cfg)
    sd = model.state_dict()
    want = {k for k in sd if not k.endswith("num_batches_tracked")}
    missing = sorted(want - set(tensors))
    unexpected = sorted(set(tensors) - want)
    bad_shape = sorted(k for k in want & set(tensors) if tuple(tensors[k].shape) != tuple(sd[k].shape))
    if missing or unexpected or bad_shape:
        msg = [f"{weights}: does not match the reference model (config: {cfg_path or 'file metadata'})"]
        if missing:
            msg.append(f"  missing ({len(missing)}): " + ", ".join(missing[:20]) + (" ..." if len(missing) > 20 else ""))
        if unexpected:
            msg.append(f"  unexpected ({len(unexpected)}): " + ", ".join(unexpected[:20]) + (" ..." if len(unexpected) > 20 else ""))
        for k in bad_shape[:20]:
            msg.append(f"  shape of {k}: file {list(tensors[k].shape)}, model {list(sd[k].shape)}")
        raise SystemExit("\n".join(msg))
    new = {k: torch.from_numpy(tensors[k].astype("float32")) for k in want}
    res = model.load_state_dict(new, strict=False)
    assert all(k.endswith("num_batches_tracked") for k in res.missing_keys) and not res.unexpected_keys, res
    return model, cfg


def blas_library():
    """The BLAS shared library this process has mapped (torch's non-oneDNN GEMMs and torchvision's
    deform_conv2d go through it): Debian's python3-torch links libblas.so.3, which is the slow netlib
    reference BLAS unless an optimised one (OpenBLAS) is installed or put first on LD_LIBRARY_PATH."""
    torch.mm(torch.ones(64, 64), torch.ones(64, 64))
    libs = []
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                p = line.split()[-1]
                if ("blas" in p or "mkl" in p) and p.startswith("/") and p not in libs:
                    libs.append(p)
    except OSError:
        return "?"
    names = [os.path.realpath(p) for p in libs]
    if any("openblas" in n for n in names):
        return "openblas (" + next(n for n in names if "openblas" in n) + ")"
    if any("mkl" in n for n in names):
        return "mkl"
    if any("/blas/libblas" in n for n in names):
        return "reference (netlib " + next(n for n in names if "/blas/libblas" in n) + ")"
    return ", ".join(names) or "none mapped"


def median_ms(fn, iters, warmup):
    for _ in range(warmup):
        fn()
    t = []
    for i in range(iters):
        a = time.perf_counter()
        fn()
        t.append((time.perf_counter() - a) * 1e3)
        print(f"iter {i}: {t[-1]:.1f} ms", file=sys.stderr, flush=True)
    return statistics.median(t)


def make_targets(batch, imgsz, nc, seed=0):
    """3 boxes per image (image, class, cx, cy, w, h normalised) and the matching rectangular masks."""
    g = torch.Generator().manual_seed(seed)
    rows = []
    masks = torch.zeros(batch, nc, imgsz, imgsz)
    for b in range(batch):
        for k in range(3):
            c = k % nc
            w, h = (0.08 + 0.3 * torch.rand(2, generator=g)).tolist()
            cx = 0.5 * w + (1 - w) * torch.rand(1, generator=g).item()
            cy = 0.5 * h + (1 - h) * torch.rand(1, generator=g).item()
            rows.append([b, c, cx, cy, w, h])
            x1, x2 = round((cx - w / 2) * imgsz), round((cx + w / 2) * imgsz)
            y1, y2 = round((cy - h / 2) * imgsz), round((cy + h / 2) * imgsz)
            masks[b, c, y1:y2, x1:x2] = 1.0
    return torch.tensor(rows, dtype=torch.float64), masks


def bench_infer(model, x, a):
    model.eval()
    res = {}
    with torch.no_grad():
        if a.mode in ("best", "eager"):
            res["eager_ms"] = median_ms(lambda: model(x), a.iters, a.warmup)
        if a.mode in ("best", "frozen"):
            try:
                traced = torch.jit.trace(model, x, strict=False)
                frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
                ref_out, out = model(x), frozen(x)
                diff = max((ref_out[k] - out[k]).abs().max().item() / max(ref_out[k].abs().max().item(), 1e-12)
                           for k in ref_out)
                if diff > 1e-3:
                    raise RuntimeError(f"frozen model differs from eager by {diff:.2e} (relative)")
                res["frozen_ms"] = median_ms(lambda: frozen(x), a.iters, a.warmup)
            except Exception as e:  # noqa: BLE001 - report and fall back to eager
                print(f"model_torch: frozen/optimized model not usable: {e}", file=sys.stderr)
                res["frozen_error"] = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
                if "eager_ms" not in res:
                    res["eager_ms"] = median_ms(lambda: model(x), a.iters, a.warmup)
    mode = min((k for k in ("eager_ms", "frozen_ms") if k in res), key=lambda k: res[k])
    res["mode"] = mode[:-3]
    res["ms_per_iter"] = res[mode]
    return res


def bench_train(model, cfg, x, a):
    from make_loss_fixtures import DetCfg, compute_loss, seg_loss  # noqa: E402 (imports torchvision)
    model.train()
    nc = cfg["nc"]
    dcfg = DetCfg(nc, a.imgsz, (a.imgsz, a.imgsz), a.batch)
    targets, masks = make_targets(a.batch, a.imgsz, nc)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.937, 0.999))
    lam_seg = 1.0
    state = {}

    def step():
        out = model(x)
        det, _, _, _, _ = compute_loss([out[f"det.{i}"] for i in range(3)], targets, dcfg)
        loss = det
        if "seg" in out:
            loss = loss + lam_seg * seg_loss(out["seg"], masks)[0] * a.batch
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        state["loss"] = loss.item()

    ms = median_ms(step, a.iters, a.warmup)
    return {"ms_per_iter": ms, "mode": "eager", "loss": state["loss"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", choices=("infer", "train"), required=True)
    ap.add_argument("--weights", required=True, help="float32/float16 safetensors with the AeroLite tensor names")
    ap.add_argument("--cfg", help="model config JSON (default: the weights' metadata)")
    ap.add_argument("--imgsz", type=int, default=None, help="default 640 (infer) / 320 (train)")
    ap.add_argument("--batch", type=int, default=None, help="default 1 (infer) / 8 (train)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--mode", choices=("best", "eager", "frozen"), default="best", help="infer only")
    a = ap.parse_args()
    if a.imgsz is None:
        a.imgsz = 640 if a.task == "infer" else 320
    if a.batch is None:
        a.batch = 1 if a.task == "infer" else 8
    if a.imgsz <= 0 or a.imgsz % 32:
        ap.error("--imgsz must be a positive multiple of 32")
    torch.set_num_threads(a.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    torch.manual_seed(0)
    model, cfg = load_model(a.weights, a.cfg)
    x = torch.rand(a.batch, 3, a.imgsz, a.imgsz, generator=torch.Generator().manual_seed(1))
    res = bench_infer(model, x, a) if a.task == "infer" else bench_train(model, cfg, x, a)
    ms = res.pop("ms_per_iter")
    line = {"impl": "pytorch", "task": a.task, "imgsz": a.imgsz, "batch": a.batch, "threads": a.threads,
            "ms_per_iter": round(ms, 2), "img_per_s": round(a.batch * 1000.0 / ms, 3),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0),
            "iters": a.iters, "warmup": a.warmup}
    line.update({k: (round(v, 2) if isinstance(v, float) else v) for k, v in res.items()})
    line["torch"] = torch.__version__
    line["blas"] = blas_library()
    print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
