#!/usr/bin/python3
"""Whole-model PyTorch reference fixtures for AeroLite-MDNet (tests/reference/aerolite_mdnet.py).

Run from the repository root with Debian's PyTorch (torch 1.13, torchvision 0.14):

    /usr/bin/python3 tests/reference/make_model_fixtures.py [--out DIR]

Small model: width_multiple 0.0625 (channels (8,8,16,32,64)), depth_multiple 0.33 (repeats
(1,2,3,1)), nc 3, input (2,3,64,64). Files (see tests/reference/README.md, "Model fixtures"):

  model_weights.safetensors        union of the tensors of all variants, SPEC state_dict names (BN
                                   running stats: the default variant's)
  model_weights_dcnv1.safetensors  backbone.downK.offset.{weight,bias} with 2k^2 = 18 channels
                                   (modulated=false); same names as the 27-channel ones
  model_input.safetensors          `input` (2,3,64,64), U[0,1)
  model_R.safetensors              `R.det.0..2`, `R.seg`: the fixed random tensors of the loss
  model_<tag>.safetensors          per variant (tag sca{0,1}_ca{0,1}_seg{0,1}_dcn{0,1}_mod{0,1}):
        eval.running.<bn>.running_mean / .running_var   the variant's BN running stats: load them
                                   over model_weights' before running (eval and train)
        eval.<out>                 outputs in eval mode (running BN stats)
        train.<out>                outputs in training mode (batch BN stats), one forward
        train.running.<bn>.running_mean / .running_var   BN buffers after that forward
        grad.<param>               d L / d param, L = sum_o sum(train.o * R.o) (not in the 4 files
                                   listed in NO_GRAD_VARIANTS: size limit; metadata has_grads)
      metadata: config (JSON, models/aerolite-mdnet.json keys), weights (JSON list of the
      state_dict names the variant loads), weights_dcnv1 (the subset to take from
      model_weights_dcnv1.safetensors), kinks (distances to non-differentiable points), ...

All values are drawn in float64 with fixed per-tensor seeds and rounded to float32; every
computation runs in float64 (model.double()); all stored tensors are float32.
"""
import argparse
import itertools
import json
import math
import os
import sys
import zlib

import numpy as np
import torch
import torch.nn.functional as F
import torchvision

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import st_io  # noqa: E402
import aerolite_mdnet as am  # noqa: E402

F64 = torch.float64
OUT_NAMES = ("det.0", "det.1", "det.2", "seg")
BATCH, IMG = 2, 64
# BN affine parameters. SPEC section 7's "alive" weights with BN weight U(0.5,1.5), bias N(0,0.1^2)
# make this 60-layer SiLU+BN net chaotic: PyTorch's own float32 forward then differs from float64
# by up to 7e-2 (relative to max|ref|) and gradients by 4e-2. A smaller gain and a positive bias
# keep SiLU in its gentler range: float32 vs float64 <= ~1e-4 for outputs, ~3e-4 for gradients,
# with outputs still spatially alive (liveness ~0.4-0.5).
BN_WEIGHT_RANGE = (0.25, 0.75)
BN_BIAS_MEAN, BN_BIAS_STD = 1.0, 0.1
OFFSET_RMS = 0.75  # target RMS (pixels) of the deformable offsets, training mode, fixture input
SIZE_LIMIT = 12_000_000
DCN_MARGIN = 2e-5  # min distance (px) of every DCN sample coordinate from an integer (training forward)
GAP_MARGIN = 1e-5  # min gap between the two largest values of every SA channel-max / SPPF pool window
MAX_ATTEMPTS = 200
# gradients are left out (size limit) for the four variants with exactly one of sca/ca/seg/dcn on
NO_GRAD_VARIANTS = ("sca1_ca0_seg0_dcn0_mod1", "sca0_ca1_seg0_dcn0_mod1", "sca0_ca0_seg1_dcn0_mod1",
                    "sca0_ca0_seg0_dcn1_mod1")
INIT_DESC = ("conv weights (all 4-d except offset convs) N(0, 2/fan_in) (Kaiming normal, fan_in); "
             "BN weight U(0.25,0.75), bias N(1,0.1^2); ca.fc.weight N(0,1/c); all other biases N(0,0.1^2); "
             "offset-conv weights N(0,1) scaled per layer so that the offsets (before bias) have RMS 0.75 px "
             "in a training-mode forward of this file's variant on model_input; BN running_mean = "
             "mu + sigma*N(0,0.1^2), running_var = sigma^2*U(0.5,1.5), mu and sigma^2 the per-channel mean and "
             "biased variance of the BN input in an eval-mode pass of the variant (layer by layer); the stats "
             "here are the default variant's, each model_<tag> file has its own as eval.running.*; all float32")

SMALL_CONFIG = {
    "name": "aerolite-mdnet",
    "nc": 3,
    "names": ["nest", "qrcode", "house"],
    "width_multiple": 0.0625,
    "depth_multiple": 0.33,
    "anchors": [[10, 13, 16, 30, 33, 23], [30, 61, 62, 45, 59, 119], [116, 90, 156, 198, 373, 326]],
    "imgsz": IMG,
    "sca": True,
    "ca": True,
    "seg": True,
    "dcn": True,
    "modulated": True,
}


def tag_of(cfg):
    return "sca{:d}_ca{:d}_seg{:d}_dcn{:d}_mod{:d}".format(cfg["sca"], cfg["ca"], cfg["seg"], cfg["dcn"],
                                                           cfg["modulated"])


def variants():
    out = []
    for sca, ca, seg, dcn in itertools.product((True, False), repeat=4):
        out.append(am.variant(SMALL_CONFIG, sca=sca, ca=ca, seg=seg, dcn=dcn, modulated=True))
    out.append(am.variant(SMALL_CONFIG, modulated=False))
    return out


def r32(t):
    return t.detach().to(torch.float32).to(F64)


def gen(name, salt=""):
    g = torch.Generator()
    g.manual_seed(zlib.crc32((salt + name).encode()) + 7000)
    return g


# ----------------------------------------------------------------------------------------------
# weights
# ----------------------------------------------------------------------------------------------
def init_tensor(name, shape, salt=""):
    """The SPEC section 7 'alive' init for one state_dict tensor (offset weights: unit normal,
    scaled later by calibrate)."""
    g = gen(name, salt)
    normal = lambda std: torch.randn(*shape, generator=g, dtype=F64) * std
    uniform = lambda lo, hi: torch.rand(*shape, generator=g, dtype=F64) * (hi - lo) + lo
    if name.endswith("bn.weight"):
        return uniform(*BN_WEIGHT_RANGE)
    if name.endswith("bn.bias"):
        return normal(BN_BIAS_STD) + BN_BIAS_MEAN
    if name.endswith("bn.running_var"):  # v0 of running_stats()
        return uniform(0.5, 1.5)
    if name.endswith("bn.running_mean"):  # m0 of running_stats()
        return normal(0.1)
    if name.endswith("offset.weight"):
        return normal(1.0)
    if name.endswith("fc.weight"):  # ChannelAttention Linear(c, c)
        return normal(1.0 / math.sqrt(shape[1]))
    if name.endswith(".bias"):  # fc, offset conv, detect, seg.logits
        return normal(0.1)
    if name.endswith("weight") and len(shape) == 4:  # every conv: Kaiming normal, fan_in, gain sqrt(2)
        fan_in = shape[1] * shape[2] * shape[3]
        return normal(math.sqrt(2.0 / fan_in))
    raise ValueError(f"no init rule for {name} {shape}")


def sd_shapes(model):
    return {k: tuple(v.shape) for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}


def load_weights(model, weights, dcnv1=None, running=None):
    """Copy the variant's tensors into `model` by state_dict name: from `dcnv1` where the shapes
    say so (modulated=false offset convs), BN running stats from `running` when given, else from
    `weights`. Returns (names, names taken from dcnv1)."""
    names, from_v1 = [], []
    with torch.no_grad():
        for k, v in model.state_dict().items():
            if k.endswith("num_batches_tracked"):
                continue
            src = weights
            if running is not None and (k.endswith("running_mean") or k.endswith("running_var")):
                src = running
            elif dcnv1 is not None and k in dcnv1 and tuple(weights[k].shape) != tuple(v.shape):
                src = dcnv1
                from_v1.append(k)
            if k not in src or tuple(src[k].shape) != tuple(v.shape):
                raise KeyError(f"no tensor {k} {tuple(v.shape)}")
            v.copy_(src[k])
            names.append(k)
    return names, from_v1


def build(cfg, weights, dcnv1, running=None):
    torch.manual_seed(0)  # construction init is overwritten; seed only for tidiness
    model = am.AeroLiteMDNet(cfg).double()
    names, from_v1 = load_weights(model, weights, dcnv1, running)
    return model, names, from_v1


def module_names(model):
    return {id(m): n for n, m in model.named_modules()}


def calibrate_offsets(cfg, weights, dcnv1, x, target_rms=OFFSET_RMS):
    """Scale the unit-normal offset-conv weights of down1..down4 so that the 2k^2 offset channels
    (before the bias) have RMS `target_rms` pixels in a training-mode forward of `cfg` on the
    fixture input (BN on batch statistics, so the scale carries over to the other variants).
    One forward: pre-hooks fix the layers in execution order. Updates weights / dcnv1 in place."""
    store = dcnv1 if not cfg["modulated"] else weights
    model, _, _ = build(cfg, weights, dcnv1)
    model.train()
    names = module_names(model)
    scales = {}

    def hook(mod, inp):
        name = names[id(mod)] + ".weight"
        kk2 = 2 * mod.kernel_size[0] * mod.kernel_size[1]
        pre = F.conv2d(inp[0], mod.weight[:kk2], None, mod.stride, mod.padding)
        s = target_rms / pre.pow(2).mean().sqrt().item()
        mod.weight.copy_(r32(mod.weight * s))
        store[name] = mod.weight.detach().clone()
        scales[name] = s

    hooks = [m.offset.register_forward_pre_hook(hook) for m in model.modules() if isinstance(m, am.DCNv2)]
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    return scales


def running_stats(cfg, weights, dcnv1, x):
    """The variant's BN running stats: one eval-mode forward in which a pre-hook sets, layer by
    layer in execution order, running_mean = mu + sigma * m0 and running_var = sigma^2 * v0, where
    mu, sigma^2 are the per-channel mean and biased variance of that BN's input (batch, H, W) and
    m0 ~ N(0, 0.1^2), v0 ~ U(0.5, 1.5) are the values drawn for that tensor (`weights`'
    raw draws). Eval mode then normalises like a trained network, and every variant gets
    its own statistics (statistics fitted to one variant blow up in another: SA/CA/DCN
    masks change the scale of each stage, and the mismatches compound)."""
    model, _, _ = build(cfg, weights, dcnv1)
    model.eval()
    names = module_names(model)
    out = {}

    def hook(mod, inp):
        name = names[id(mod)]
        mu = inp[0].mean((0, 2, 3))
        var = inp[0].var((0, 2, 3), unbiased=False)
        mod.running_mean.copy_(r32(mu + var.sqrt() * mod.running_mean))
        mod.running_var.copy_(r32(var * mod.running_var))
        out[name + ".running_mean"] = mod.running_mean.detach().clone()
        out[name + ".running_var"] = mod.running_var.detach().clone()

    hooks = [m.register_forward_pre_hook(hook) for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    return out


def make_weights(x, attempt=0):
    """Returns (weights, dcnv1, draws, scales, scales_v1). `weights` holds the default variant's
    running stats; `draws` keeps the raw running-stat draws (m0, v0) for the other variants.
    attempt salts the offset-conv biases (main: first attempt whose training forwards keep clear
    of the gradient kinks)."""
    union = {}
    for cfg in (SMALL_CONFIG, am.variant(SMALL_CONFIG, dcn=False)):
        union.update(sd_shapes(am.AeroLiteMDNet(cfg)))
    v1_shapes = {k: s for k, s in sd_shapes(am.AeroLiteMDNet(am.variant(SMALL_CONFIG, modulated=False))).items()
                 if ".offset." in k}
    salt = lambda k: f"try{attempt}:" if (attempt and k.endswith("offset.bias")) else ""
    weights = {k: r32(init_tensor(k, s, salt(k))) for k, s in sorted(union.items())}
    dcnv1 = {k: r32(init_tensor(k, s, "dcnv1:" + salt(k))) for k, s in sorted(v1_shapes.items())}
    scales = calibrate_offsets(SMALL_CONFIG, weights, dcnv1, x)
    scales_v1 = calibrate_offsets(am.variant(SMALL_CONFIG, modulated=False), weights, dcnv1, x)
    draws = {k: v for k, v in weights.items() if k.endswith("running_mean") or k.endswith("running_var")}
    weights.update(running_stats(SMALL_CONFIG, weights, dcnv1, x))
    return weights, dcnv1, draws, scales, scales_v1


# ----------------------------------------------------------------------------------------------
# kink report: how close the training forward comes to points where a gradient is discontinuous
# ----------------------------------------------------------------------------------------------
def top2_gap(v, dim):
    t = v.topk(2, dim=dim).values
    return (t.select(dim, 0) - t.select(dim, 1)).min().item()


class KinkMonitor:
    def __init__(self, model):
        self.stats = {"dcn_min_dist_to_integer": math.inf, "sa_min_top2_gap": math.inf,
                      "sppf_min_top2_gap": math.inf, "offset_rms": [], "mask_range": [1.0, 0.0]}
        self.hooks = []
        for mod in model.modules():
            if isinstance(mod, am.DCNv2):
                self.hooks.append(mod.register_forward_hook(self._dcn))
            elif isinstance(mod, am.SpatialAttention):
                self.hooks.append(mod.register_forward_hook(self._sa))
            elif isinstance(mod, am.SPPF):
                self.hooks.append(mod.cv1.register_forward_hook(self._sppf))

    def _upd(self, key, v):
        self.stats[key] = min(self.stats[key], v)

    def _dcn(self, mod, inp, out):
        with torch.no_grad():
            x = inp[0]
            off, mask = mod.offsets_and_mask(x)
            self.stats["offset_rms"].append(off.pow(2).mean().sqrt().item())
            if mask is not None:
                mr = self.stats["mask_range"]
                mr[0], mr[1] = min(mr[0], mask.min().item()), max(mr[1], mask.max().item())
            B, _, OH, OW = off.shape
            k = mod.k
            oy = torch.arange(OH, dtype=F64).view(1, 1, OH, 1) * mod.s - mod.p
            ox = torch.arange(OW, dtype=F64).view(1, 1, 1, OW) * mod.s - mod.p
            ky = torch.arange(k, dtype=F64).repeat_interleave(k).view(1, -1, 1, 1)
            kx = torch.arange(k, dtype=F64).repeat(k).view(1, -1, 1, 1)
            py = oy + ky + off[:, 0::2]
            px = ox + kx + off[:, 1::2]
            d = torch.cat(((py - py.round()).abs().flatten(), (px - px.round()).abs().flatten()))
            self._upd("dcn_min_dist_to_integer", d.min().item())

    def _sa(self, mod, inp, out):
        with torch.no_grad():
            if inp[0].shape[1] > 1:
                self._upd("sa_min_top2_gap", top2_gap(inp[0], 1))

    def _sppf(self, mod, inp, out):
        with torch.no_grad():
            B, C, H, W = out.shape
            pad = F.pad(out, (2, 2, 2, 2), value=-math.inf)
            win = F.unfold(pad.reshape(B * C, 1, H + 4, W + 4), 5)  # (B*C, 25, H*W)
            self._upd("sppf_min_top2_gap", top2_gap(win, 1))

    def remove(self):
        for h in self.hooks:
            h.remove()


# ----------------------------------------------------------------------------------------------
# per-variant fixture
# ----------------------------------------------------------------------------------------------
def spatial_liveness(o):
    """std over (H, W), averaged over (B, C), relative to the RMS of the tensor."""
    return (o.std(dim=(2, 3)).mean() / o.pow(2).mean().sqrt()).item()


def run_variant(cfg, weights, dcnv1, draws, x, R):
    base = dict(weights)
    base.update(draws)  # raw running-stat draws: running_stats() fits them to this variant
    running = running_stats(cfg, base, dcnv1, x)
    model, names, from_v1 = build(cfg, weights, dcnv1, running)
    # eval
    model.eval()
    with torch.no_grad():
        ev = model(x)
    # one training forward + backward
    model.train()
    mon = KinkMonitor(model)
    tr = model(x)
    mon.remove()
    loss = sum((tr[k] * R[k]).sum() for k in OUT_NAMES if k in tr)
    model.zero_grad(set_to_none=True)
    loss.backward()
    t = {"eval.running." + k: v for k, v in running.items()}
    for k, v in ev.items():
        t["eval." + k] = v
    for k, v in tr.items():
        t["train." + k] = v.detach()
    for k, v in model.state_dict().items():
        if k.endswith("running_mean") or k.endswith("running_var"):
            t["train.running." + k] = v
    params = list(model.named_parameters())
    no_grad = [k for k, p in params if p.grad is None]
    if no_grad:
        raise AssertionError(f"{tag_of(cfg)}: parameters without gradient: {no_grad}")
    for k, p in params:
        t["grad." + k] = p.grad
    diag = {"loss": loss.item(),
            "liveness_eval": {k: round(spatial_liveness(v), 4) for k, v in ev.items()},
            "liveness_train": {k: round(spatial_liveness(v.detach()), 4) for k, v in tr.items()},
            "eval_train_max_abs_diff": {k: (ev[k] - tr[k]).abs().max().item() for k in ev},
            "kinks": mon.stats,
            "n_params": sum(p.numel() for _, p in params),
            "zero_grad_params": [k for k, p in params if p.grad.abs().max().item() == 0.0]}
    return t, names, from_v1, diag


def to32(tensors, what):
    out = {}
    for k, v in tensors.items():
        a = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what}: tensor {k} is not finite")
        out[k] = a.astype(np.float32)
    return out


def kink_scan(weights, dcnv1, x):
    """Training-mode forwards of all variants; returns {tag: KinkMonitor.stats}."""
    out = {}
    for cfg in variants():
        model, _, _ = build(cfg, weights, dcnv1)
        model.train()
        mon = KinkMonitor(model)
        with torch.no_grad():
            model(x)
        mon.remove()
        out[tag_of(cfg)] = mon.stats
    return out


def kinks_ok(stats):
    return all(s["dcn_min_dist_to_integer"] >= DCN_MARGIN and s["sa_min_top2_gap"] >= GAP_MARGIN
               and s["sppf_min_top2_gap"] >= GAP_MARGIN for s in stats.values())


def verify_from_files(out_dir, dtype):
    """Replays every variant from the written files only (the way the C++ test does): builds the
    model from the `config` metadata, loads the `weights` names from model_weights (the
    `weights_dcnv1` ones from model_weights_dcnv1, running stats from eval.running.*), runs eval and
    training forwards and the backward of L in `dtype`, and returns the worst relative error
    max|err| / max|ref| per kind of tensor."""
    W, _ = st_io.load(os.path.join(out_dir, "model_weights.safetensors"))
    V1, _ = st_io.load(os.path.join(out_dir, "model_weights_dcnv1.safetensors"))
    X, _ = st_io.load(os.path.join(out_dir, "model_input.safetensors"))
    RR, _ = st_io.load(os.path.join(out_dir, "model_R.safetensors"))
    tt = lambda a: torch.from_numpy(np.array(a)).to(dtype)
    worst = {}
    for cfg in variants():
        T, meta = st_io.load(os.path.join(out_dir, f"model_{tag_of(cfg)}.safetensors"))
        model = am.AeroLiteMDNet(json.loads(meta["config"])).to(dtype)
        names, from_v1 = json.loads(meta["weights"]), set(json.loads(meta["weights_dcnv1"]))
        sd = model.state_dict()
        assert sorted(names) == sorted(k for k in sd if not k.endswith("num_batches_tracked"))
        with torch.no_grad():
            for k in names:
                if "eval.running." + k in T:
                    src = T["eval.running." + k]
                else:
                    src = V1[k] if k in from_v1 else W[k]
                sd[k].copy_(tt(src))
        x = tt(X["input"])

        def rel(kind, got, ref):
            ref = tt(ref)
            e = ((got.detach() - ref).abs().max() / ref.abs().max().clamp_min(1e-30)).item()
            worst[kind] = max(worst.get(kind, 0.0), e)

        model.eval()
        with torch.no_grad():
            ev = model(x)
        model.train()
        tr = model(x)
        loss = sum((tr[k] * tt(RR["R." + k])).sum() for k in tr)
        loss.backward()
        for k in tr:
            rel("eval." + k, ev[k], T["eval." + k])
            rel("train." + k, tr[k], T["train." + k])
        for k, v in model.state_dict().items():
            if k.endswith("running_mean") or k.endswith("running_var"):
                rel("train.running", v, T["train.running." + k])
        for k, p in model.named_parameters():
            if "grad." + k in T:
                rel("grad", p.grad, T["grad." + k])
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(HERE, "fixtures"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    common_meta = {"generator": "tests/reference/make_model_fixtures.py", "torch": torch.__version__,
                   "torchvision": torchvision.__version__}
    written = []

    def save(name, tensors, meta):
        path = os.path.join(args.out, name + ".safetensors")
        st_io.save(path, to32(tensors, name), {**common_meta, **meta})
        written.append(path)
        print(f"wrote {path} ({os.path.getsize(path):,} bytes, {len(tensors)} tensors)")

    # input
    g = torch.Generator()
    g.manual_seed(7001)
    x = r32(torch.rand(BATCH, 3, IMG, IMG, generator=g, dtype=F64))

    # weights: first attempt (offset-bias salt) whose training forwards stay clear of the kinks
    for attempt in range(MAX_ATTEMPTS):
        weights, dcnv1, draws, scales, scales_v1 = make_weights(x, attempt)
        kinks = kink_scan(weights, dcnv1, x)
        if kinks_ok(kinks):
            break
    else:
        raise SystemExit(f"no weights clear of the kinks in {MAX_ATTEMPTS} attempts")
    print(f"weights: attempt {attempt} (offset-conv bias salt) is clear of the kinks "
          f"(DCN >= {DCN_MARGIN:g} px, SA/SPPF top-2 gaps >= {GAP_MARGIN:g})")

    # R: fixed random loss weights with the output shapes
    probe = am.AeroLiteMDNet(SMALL_CONFIG).double().eval()
    with torch.no_grad():
        shapes = {k: tuple(v.shape) for k, v in probe(x).items()}
    g.manual_seed(7002)
    R = {k: r32(torch.randn(*shapes[k], generator=g, dtype=F64)) for k in OUT_NAMES}

    wmeta = {"init": INIT_DESC, "attempt": str(attempt)}
    save("model_weights", weights, {**wmeta, "config": json.dumps(SMALL_CONFIG),
                                    "offset_scales": json.dumps(scales)})
    save("model_weights_dcnv1", dcnv1, {**wmeta, "config": json.dumps(am.variant(SMALL_CONFIG, modulated=False)),
                                        "offset_scales": json.dumps(scales_v1)})
    save("model_input", {"input": x}, {"distribution": "U[0,1), float32, generator seed 7001"})
    save("model_R", {"R." + k: v for k, v in R.items()},
         {"loss": "L = sum over outputs o of sum(train.o * R.o); the R.seg term is dropped when seg=false",
          "distribution": "N(0,1), float32, generator seed 7002"})

    summary = []
    for cfg in variants():
        tag = tag_of(cfg)
        with_grads = tag not in NO_GRAD_VARIANTS
        t, names, from_v1, diag = run_variant(cfg, weights, dcnv1, draws, x, R)
        if tag == tag_of(SMALL_CONFIG):  # the shared file holds the default variant's running stats
            for k, v in t.items():
                if k.startswith("eval.running."):
                    assert torch.equal(v, weights[k[len("eval.running."):]]), k
        if not with_grads:
            t = {k: v for k, v in t.items() if not k.startswith("grad.")}
        meta = {"config": json.dumps(cfg), "weights": json.dumps(names), "weights_dcnv1": json.dumps(from_v1),
                "loss": json.dumps(diag["loss"]), "kinks": json.dumps(diag["kinks"]),
                "has_grads": json.dumps(with_grads), "dtype": "float32 (computed in float64)",
                "running_stats": "BN running_mean/var: eval.running.<name> of this file (not model_weights')"}
        save("model_" + tag, t, meta)
        summary.append((tag, with_grads, diag))
        if diag["zero_grad_params"]:
            print(f"  WARNING: all-zero gradients: {diag['zero_grad_params']}")

    # reload check
    for path in written:
        tensors, meta = st_io.load(path)
        for k, a in tensors.items():
            assert a.dtype == np.float32 and np.all(np.isfinite(a)), (path, k)
    for cfg in variants():
        tensors, meta = st_io.load(os.path.join(args.out, f"model_{tag_of(cfg)}.safetensors"))
        assert json.loads(meta["config"]) == cfg
        for k in OUT_NAMES:
            if k == "seg" and not cfg["seg"]:
                assert "eval.seg" not in tensors and "train.seg" not in tensors
                continue
            assert tensors["eval." + k].shape == R[k].shape and tensors["train." + k].shape == R[k].shape

    print()
    print("liveness = std over (H,W), averaged over (B,C), / RMS;  kinks in the training forward")
    print("| variant | grads | params | loss | liveness eval det.0/1/2/seg | liveness train | "
          "max abs(eval-train) | offset RMS px | DCN min dist to int | SA min gap | SPPF min gap |")
    print("|---|---|---:|---:|---|---|---:|---:|---:|---:|---:|")
    for tag, wg, d in summary:
        le = "/".join(f"{v:.2f}" for v in d["liveness_eval"].values())
        lt = "/".join(f"{v:.2f}" for v in d["liveness_train"].values())
        kk = d["kinks"]
        dcn = kk["dcn_min_dist_to_integer"]
        diff = max(d["eval_train_max_abs_diff"].values())
        orms = "-" if not kk["offset_rms"] else "/".join(f"{v:.2f}" for v in kk["offset_rms"])
        print(f"| {tag} | {'yes' if wg else 'no'} | {d['n_params']:,} | {d['loss']:.4f} | {le} | {lt} | {diff:.3g} | "
              f"{orms} | {'-' if dcn == math.inf else f'{dcn:.2e}'} | {kk['sa_min_top2_gap']:.2e} | "
              f"{kk['sppf_min_top2_gap']:.2e} |")
    print("offset-conv weight scales (DCNv2):", {k: round(v, 5) for k, v in scales.items()})
    print("offset-conv weight scales (DCNv1):", {k: round(v, 5) for k, v in scales_v1.items()})
    total = sum(os.path.getsize(p) for p in written)
    print()
    for p in written:
        print(f"  {os.path.basename(p):45s} {os.path.getsize(p):>10,}")
    print(f"{len(written)} files, total {total:,} bytes ({total / 2**20:.2f} MiB)")
    print()
    for dtype, tol in ((torch.float64, 1e-6), (torch.float32, 1e-3)):
        worst = verify_from_files(args.out, dtype)
        print(f"replay from the files in {str(dtype)[6:]}: worst max|err|/max|ref|: "
              + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
        bad = {k: v for k, v in worst.items() if v > tol}
        if bad:
            raise SystemExit(f"replay in {dtype} exceeds {tol}: {bad}")
    if total > SIZE_LIMIT:
        raise SystemExit(f"total size {total} exceeds {SIZE_LIMIT}")


if __name__ == "__main__":
    main()
