#!/usr/bin/python3
"""Generate the PyTorch reference fixtures for AeroLite's op tests.

Run from the repository root with Debian's PyTorch (torch 1.13, torchvision 0.14):

    /usr/bin/python3 tests/reference/make_fixtures.py [--out DIR]

Conventions (see tests/reference/README.md for the full description):
  * every random input is drawn with a fixed per-fixture seed, rounded to float32, and then
    converted to float64; all reference computations run in float64;
  * every tensor is stored as float32 (safetensors, written with st_io.py);
  * gradients are of L = sum(output * grad_output) with a random grad_output stored in the file
    (scalar losses: gradient of the loss itself, i.e. grad_output = 1);
  * op parameters are stored as a JSON string under the metadata key "params".
"""
import argparse
import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
from torchvision.ops import deform_conv2d

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import st_io  # noqa: E402

F64 = torch.float64


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def r32(t):
    """Round to float32, then back to float64 (so the stored float32 value is the exact input)."""
    return t.detach().to(torch.float32).to(F64)


def randn(*shape, std=1.0, mean=0.0):
    return r32(torch.randn(*shape, dtype=F64) * std + mean)


def uniform(lo, hi, *shape):
    return r32(torch.rand(*shape, dtype=F64) * (hi - lo) + lo)


def leaf(t):
    return t.clone().requires_grad_(True)


def grad_of(t):
    return t.grad.detach().clone()


class Writer:
    def __init__(self, out_dir):
        self.out_dir = out_dir
        self.written = []  # (path, {name: shape}, params)

    def save(self, name, tensors, params):
        arrays = {}
        for k, v in tensors.items():
            a = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: tensor {k} is not finite")
            # float64: inputs are float32-rounded (exact in float64), references keep full precision
            arrays[k] = a.astype(np.float64)
        meta = {
            "params": json.dumps(params, sort_keys=True),
            "generator": "tests/reference/make_fixtures.py",
            "torch": torch.__version__,
            "torchvision": torchvision.__version__,
        }
        path = os.path.join(self.out_dir, name + ".safetensors")
        st_io.save(path, arrays, meta)
        self.written.append((path, {k: tuple(a.shape) for k, a in arrays.items()}, params))
        print(f"wrote {path} ({os.path.getsize(path)} bytes)")


def check_close(what, a, b, tol=1e-10):
    err = (a - b).abs().max().item() if a.numel() else 0.0
    scale = max(1.0, b.abs().max().item() if b.numel() else 0.0)
    if err > tol * scale:
        raise AssertionError(f"self-check failed: {what}: max abs err {err:g}")


# ----------------------------------------------------------------------------------------------
# 1. conv2d
# ----------------------------------------------------------------------------------------------
def make_conv2d(w, seed, name, in_shape, w_shape, bias, stride, padding, dilation, groups):
    torch.manual_seed(seed)
    x = leaf(randn(*in_shape))
    fan_in = w_shape[1] * w_shape[2] * w_shape[3]
    wt = leaf(randn(*w_shape, std=1.0 / math.sqrt(fan_in)))
    b = leaf(randn(w_shape[0], std=0.5)) if bias else None
    y = F.conv2d(x, wt, b, stride=stride, padding=padding, dilation=dilation, groups=groups)
    go = randn(*y.shape)
    (y * go).sum().backward()
    t = {"input": x, "weight": wt, "grad_output": go, "output": y,
         "grad_input": grad_of(x), "grad_weight": grad_of(wt)}
    if bias:
        t["bias"] = b
        t["grad_bias"] = grad_of(b)
    w.save(name, t, {"stride": list(stride), "padding": list(padding),
                     "dilation": list(dilation), "groups": groups})


def fixtures_conv2d(w):
    make_conv2d(w, 101, "conv2d_basic", (2, 3, 7, 6), (4, 3, 3, 3), True, (1, 1), (1, 1), (1, 1), 1)
    make_conv2d(w, 102, "conv2d_strided_dilated_groups", (2, 4, 9, 8), (6, 2, 3, 3), True,
                (2, 2), (2, 2), (2, 2), 2)
    make_conv2d(w, 103, "conv2d_1x1", (2, 8, 5, 5), (6, 8, 1, 1), False, (1, 1), (0, 0), (1, 1), 1)
    make_conv2d(w, 104, "conv2d_stem", (1, 3, 16, 16), (8, 3, 6, 6), False, (2, 2), (2, 2), (1, 1), 1)
    make_conv2d(w, 105, "conv2d_asym", (1, 3, 7, 9), (5, 3, 3, 2), True, (2, 1), (1, 0), (1, 2), 1)


# ----------------------------------------------------------------------------------------------
# 2. deform_conv2d (torchvision) + an independent pure-PyTorch reference used as a self-check
# ----------------------------------------------------------------------------------------------
def _sample_grid(H, W, OH, OW, kh, kw, stride, padding, dilation):
    oy = torch.arange(OH, dtype=F64).view(1, OH, 1)
    ox = torch.arange(OW, dtype=F64).view(1, 1, OW)
    ky = torch.arange(kh, dtype=F64).repeat_interleave(kw).view(-1, 1, 1)
    kx = torch.arange(kw, dtype=F64).repeat(kh).view(-1, 1, 1)
    base_y = oy * stride[0] - padding[0] + ky * dilation[0]  # (K, OH, 1)
    base_x = ox * stride[1] - padding[1] + kx * dilation[1]  # (K, 1, OW)
    return base_y.expand(-1, OH, OW), base_x.expand(-1, OH, OW)


def deform_conv2d_reference(x, offset, mask, weight, bias, stride, padding, dilation):
    """DCN v1/v2 with bilinear sampling, zero outside the image (corner-wise), groups = 1."""
    B, C, H, W = x.shape
    O, _, kh, kw = weight.shape
    K = kh * kw
    OH, OW = offset.shape[2], offset.shape[3]
    by, bx = _sample_grid(H, W, OH, OW, kh, kw, stride, padding, dilation)
    py = by.unsqueeze(0) + offset[:, 0::2]  # (B, K, OH, OW)
    px = bx.unsqueeze(0) + offset[:, 1::2]
    y0 = torch.floor(py.detach())
    x0 = torch.floor(px.detach())
    ly, lx = py - y0, px - x0
    flat = x.reshape(B, C, H * W)
    val = 0
    for dy, wy in ((0, 1 - ly), (1, ly)):
        for dx, wx in ((0, 1 - lx), (1, lx)):
            yy, xx = y0 + dy, x0 + dx
            valid = ((yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)).to(F64)
            idx = (yy.clamp(0, H - 1) * W + xx.clamp(0, W - 1)).long().view(B, 1, -1).expand(B, C, -1)
            v = flat.gather(2, idx).view(B, C, K, OH, OW)
            val = val + v * (wy * wx * valid).unsqueeze(1)
    if mask is not None:
        val = val * mask.unsqueeze(1)
    out = torch.einsum("bckhw,ock->bohw", val, weight.reshape(O, C, K))
    return out + bias.view(1, O, 1, 1)


def _push_off_integers(offset, base_y, base_x, margin=1e-3):
    """Nudge offsets so no sampling coordinate is within `margin` of an integer (the bilinear
    derivative w.r.t. the offset jumps there, so a float32 implementation could land on the
    other side)."""
    off = offset.clone()
    for c, base in ((0, base_y), (1, base_x)):
        for _ in range(10):
            p = base.unsqueeze(0) + off[:, c::2]
            frac = p - torch.floor(p)
            bad = (frac < margin) | (frac > 1 - margin)
            if not bad.any():
                break
            sub = off[:, c::2]
            sub[bad] += 0.01
            off[:, c::2] = r32(sub)
        else:
            raise AssertionError("could not move sample positions off integers")
    return off


def make_deform(w, seed, name, in_shape, w_shape, stride, padding, dilation, modulated):
    torch.manual_seed(seed)
    B, C, H, W = in_shape
    O, _, kh, kw = w_shape
    K = kh * kw
    OH = (H + 2 * padding[0] - dilation[0] * (kh - 1) - 1) // stride[0] + 1
    OW = (W + 2 * padding[1] - dilation[1] * (kw - 1) - 1) // stride[1] + 1
    x = randn(*in_shape)
    wt = randn(*w_shape, std=1.0 / math.sqrt(C * K))
    b = randn(O, std=0.5)
    off = randn(B, 2 * K, OH, OW, std=1.5)
    by, bx = _sample_grid(H, W, OH, OW, kh, kw, stride, padding, dilation)
    off = _push_off_integers(off, by, bx)
    m = r32(torch.sigmoid(torch.randn(B, K, OH, OW, dtype=F64))) if modulated else None

    def run(fn):
        xs, offs, ws, bs = leaf(x), leaf(off), leaf(wt), leaf(b)
        ms = leaf(m) if modulated else None
        y = fn(xs, offs, ms, ws, bs)
        return xs, offs, ms, ws, bs, y

    tv = lambda xs, offs, ms, ws, bs: deform_conv2d(xs, offs, ws, bs, stride=stride, padding=padding,
                                                     dilation=dilation, mask=ms)
    ref = lambda xs, offs, ms, ws, bs: deform_conv2d_reference(xs, offs, ms, ws, bs, stride, padding,
                                                               dilation)
    xs, offs, ms, ws, bs, y = run(tv)
    go = randn(*y.shape)
    (y * go).sum().backward()
    # independent self-check of torchvision's forward and backward
    rx, roff, rm, rw, rb, ry = run(ref)
    (ry * go).sum().backward()
    check_close(name + " output", y.detach(), ry.detach())
    for label, a, r in (("grad_input", xs, rx), ("grad_offset", offs, roff), ("grad_weight", ws, rw),
                        ("grad_bias", bs, rb)) + ((("grad_mask", ms, rm),) if modulated else ()):
        check_close(f"{name} {label}", a.grad, r.grad)

    t = {"input": x, "offset": off, "weight": wt, "bias": b, "grad_output": go, "output": y,
         "grad_input": grad_of(xs), "grad_offset": grad_of(offs), "grad_weight": grad_of(ws),
         "grad_bias": grad_of(bs)}
    if modulated:
        t["mask"] = m
        t["grad_mask"] = grad_of(ms)
    w.save(name, t, {"stride": list(stride), "padding": list(padding), "dilation": list(dilation),
                     "modulated": modulated})


def fixtures_deform(w):
    make_deform(w, 201, "deform_conv2d_modulated", (2, 3, 7, 8), (4, 3, 3, 3), (1, 1), (1, 1), (1, 1), True)
    make_deform(w, 201, "deform_conv2d_unmodulated", (2, 3, 7, 8), (4, 3, 3, 3), (1, 1), (1, 1), (1, 1),
                False)
    make_deform(w, 203, "deform_conv2d_stride2", (1, 4, 9, 9), (6, 4, 3, 3), (2, 2), (1, 1), (1, 1), True)
    make_deform(w, 204, "deform_conv2d_dilated", (1, 2, 8, 7), (3, 2, 3, 3), (1, 1), (2, 2), (2, 2), True)


# ----------------------------------------------------------------------------------------------
# 3. batch_norm2d
# ----------------------------------------------------------------------------------------------
def make_bn(w, seed, name, training, eps=1e-3, momentum=0.03):
    torch.manual_seed(seed)
    C = 4
    x = leaf(randn(3, C, 5, 6, std=2.0) + r32(torch.randn(1, C, 1, 1, dtype=F64)))
    wt = leaf(uniform(0.5, 1.5, C))
    b = leaf(randn(C, std=0.5))
    rm_in = randn(C, std=0.5)
    rv_in = uniform(0.5, 2.0, C)
    rm, rv = rm_in.clone(), rv_in.clone()
    y = F.batch_norm(x, rm, rv, wt, b, training=training, momentum=momentum, eps=eps)
    go = randn(*y.shape)
    (y * go).sum().backward()
    # self-check of the running-stat update rule
    if training:
        n = x.shape[0] * x.shape[2] * x.shape[3]
        mu = x.detach().mean((0, 2, 3))
        var_b = x.detach().var((0, 2, 3), unbiased=False)
        check_close("bn running_mean", rm, (1 - momentum) * rm_in + momentum * mu)
        check_close("bn running_var", rv, (1 - momentum) * rv_in + momentum * var_b * n / (n - 1))
    else:
        check_close("bn running_mean", rm, rm_in, 0)
        check_close("bn running_var", rv, rv_in, 0)
    w.save(name, {"input": x, "weight": wt, "bias": b, "running_mean_in": rm_in, "running_var_in": rv_in,
                  "output": y, "running_mean_out": rm, "running_var_out": rv, "grad_output": go,
                  "grad_input": grad_of(x), "grad_weight": grad_of(wt), "grad_bias": grad_of(b)},
           {"eps": eps, "momentum": momentum, "training": training})


def fixtures_bn(w):
    make_bn(w, 301, "batch_norm2d_train", True)
    make_bn(w, 302, "batch_norm2d_eval", False)


# ----------------------------------------------------------------------------------------------
# 4. max_pool2d, 5. upsample_nearest
# ----------------------------------------------------------------------------------------------
def make_maxpool(w, seed, name, in_shape, k, s, p):
    torch.manual_seed(seed)
    n = int(np.prod(in_shape))
    # distinct values (a random permutation of a float32-exact grid): no ties in any window
    x = leaf(((torch.randperm(n).to(F64) - n // 2) * 0.0625).view(*in_shape))
    y = F.max_pool2d(x, kernel_size=k, stride=s, padding=p)
    go = randn(*y.shape)
    (y * go).sum().backward()
    w.save(name, {"input": x, "output": y, "grad_output": go, "grad_input": grad_of(x)},
           {"kernel": [k, k], "stride": [s, s], "padding": [p, p]})


def make_upsample(w, seed, name, in_shape, s):
    torch.manual_seed(seed)
    x = leaf(randn(*in_shape))
    y = F.interpolate(x, scale_factor=s, mode="nearest")
    check_close(name + " output", y.detach(),
                x.detach().repeat_interleave(s, dim=2).repeat_interleave(s, dim=3), 0)
    go = randn(*y.shape)
    (y * go).sum().backward()
    w.save(name, {"input": x, "output": y, "grad_output": go, "grad_input": grad_of(x)}, {"scale": s})


def fixtures_pool_upsample(w):
    make_maxpool(w, 401, "max_pool2d_sppf", (2, 3, 9, 8), 5, 1, 2)
    make_maxpool(w, 402, "max_pool2d_k3s2", (1, 2, 9, 10), 3, 2, 1)
    make_upsample(w, 501, "upsample_nearest2x", (2, 3, 4, 5), 2)
    make_upsample(w, 502, "upsample_nearest3x", (1, 2, 3, 3), 3)


# ----------------------------------------------------------------------------------------------
# 6. focal BCE (YOLOv5 FocalLoss(BCEWithLogitsLoss(reduction="mean"))), 7. BCE with pos_weight
# ----------------------------------------------------------------------------------------------
def focal_bce(x, t, gamma, alpha):
    loss = F.binary_cross_entropy_with_logits(x, t, reduction="none")
    p = torch.sigmoid(x)
    p_t = t * p + (1 - t) * (1 - p)
    alpha_factor = t * alpha + (1 - t) * (1 - alpha)
    modulating_factor = (1.0 - p_t) ** gamma
    return (loss * alpha_factor * modulating_factor).mean()


def make_focal(w, seed, name, gamma, alpha):
    torch.manual_seed(seed)
    shape = (4, 3, 5)
    n = int(np.prod(shape))
    x = leaf(randn(*shape, std=2.0))
    kind = torch.randperm(n) % 3  # 0 -> exact 0, 1 -> exact 1, 2 -> soft
    soft = uniform(0.05, 0.95, n)
    t = torch.where(kind == 0, torch.zeros(n, dtype=F64),
                    torch.where(kind == 1, torch.ones(n, dtype=F64), soft)).view(*shape)
    loss = focal_bce(x, t, gamma, alpha)
    loss.backward()
    w.save(name, {"logits": x, "targets": t, "loss": loss, "grad_logits": grad_of(x)},
           {"gamma": gamma, "alpha": alpha})


def make_bce_pos_weight(w, seed, name):
    torch.manual_seed(seed)
    x = leaf(randn(2, 3, 4, 4, std=2.0))
    t = torch.bernoulli(torch.full((2, 3, 4, 4), 0.5, dtype=F64))
    wt = uniform(0.5, 2.0, 2, 3, 4, 4)
    pw = uniform(0.5, 3.0, 3, 1, 1)
    loss = F.binary_cross_entropy_with_logits(x, t, weight=wt, pos_weight=pw, reduction="mean")
    # self-check against the textbook formula
    xd = x.detach()
    ref = -(wt * (pw * t * F.logsigmoid(xd) + (1 - t) * F.logsigmoid(-xd))).mean()
    check_close(name, loss.detach(), ref)
    loss.backward()
    w.save(name, {"logits": x, "targets": t, "weight": wt, "pos_weight": pw, "loss": loss,
                  "grad_logits": grad_of(x)}, {"reduction": "mean"})


def fixtures_bce(w):
    make_focal(w, 601, "focal_bce_g15", 1.5, 0.25)
    make_focal(w, 601, "focal_bce_g20", 2.0, 0.25)
    make_bce_pos_weight(w, 701, "bce_with_logits_pos_weight")


# ----------------------------------------------------------------------------------------------
# 8. CIoU (YOLOv5 v7.0 utils/metrics.py bbox_iou(xywh=True, CIoU=True))
# ----------------------------------------------------------------------------------------------
def bbox_ciou(box1, box2, detach_alpha=True, eps=1e-7):
    (x1, y1, w1, h1), (x2, y2, w2, h2) = box1.chunk(4, -1), box2.chunk(4, -1)
    w1_, h1_, w2_, h2_ = w1 / 2, h1 / 2, w2 / 2, h2 / 2
    b1_x1, b1_x2, b1_y1, b1_y2 = x1 - w1_, x1 + w1_, y1 - h1_, y1 + h1_
    b2_x1, b2_x2, b2_y1, b2_y2 = x2 - w2_, x2 + w2_, y2 - h2_, y2 + h2_
    inter = (b1_x2.minimum(b2_x2) - b1_x1.maximum(b2_x1)).clamp(0) * \
            (b1_y2.minimum(b2_y2) - b1_y1.maximum(b2_y1)).clamp(0)
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = b1_x2.maximum(b2_x2) - b1_x1.minimum(b2_x1)
    ch = b1_y2.maximum(b2_y2) - b1_y1.minimum(b2_y1)
    c2 = cw ** 2 + ch ** 2 + eps
    rho2 = ((b2_x1 + b2_x2 - b1_x1 - b1_x2) ** 2 + (b2_y1 + b2_y2 - b1_y1 - b1_y2) ** 2) / 4
    v = (4 / math.pi ** 2) * (torch.atan(w2 / h2) - torch.atan(w1 / h1)).pow(2)
    if detach_alpha:
        with torch.no_grad():
            alpha = v / (v - iou + (1 + eps))
    else:
        alpha = v / (v - iou + (1 + eps))
    return (iou - (rho2 / c2 + v * alpha)).squeeze(-1)


def _ciou_boxes():
    """16 (pred, target) pairs in xywh: overlapping, nested, disjoint, identical-center."""
    g = lambda lo, hi: float(torch.empty(1, dtype=F64).uniform_(lo, hi))
    pred, tgt, kinds = [], [], []
    for _ in range(5):  # partial overlap
        tx, ty, tw, th = g(2, 18), g(2, 18), g(1.5, 6), g(1.5, 6)
        pw, ph = tw * g(0.6, 1.5), th * g(0.6, 1.5)
        pred.append([tx + g(-0.4, 0.4) * tw, ty + g(-0.4, 0.4) * th, pw, ph])
        tgt.append([tx, ty, tw, th])
        kinds.append("overlap")
    for i in range(4):  # nested (pred inside target for i < 3, target inside pred for i == 3)
        ox, oy, ow, oh = g(4, 16), g(4, 16), g(3, 8), g(3, 8)
        iw, ih = ow * g(0.2, 0.6), oh * g(0.2, 0.6)
        ix = ox + g(-0.8, 0.8) * (ow - iw) / 2
        iy = oy + g(-0.8, 0.8) * (oh - ih) / 2
        inner, outer = [ix, iy, iw, ih], [ox, oy, ow, oh]
        pred.append(inner if i < 3 else outer)
        tgt.append(outer if i < 3 else inner)
        kinds.append("nested")
    for _ in range(3):  # disjoint
        tx, ty, tw, th = g(2, 8), g(2, 8), g(1, 4), g(1, 4)
        pred.append([tx + g(5, 9), ty + g(-6, 6), g(1, 4), g(1, 4)])
        tgt.append([tx, ty, tw, th])
        kinds.append("disjoint")
    for i in range(3):  # identical centers, different w/h (i == 2: crossing boxes)
        cx, cy = g(3, 17), g(3, 17)
        tw, th = g(1.5, 6), g(1.5, 6)
        if i < 2:
            pw, ph = tw * g(0.5, 0.9), th * g(1.1, 1.6)
        else:
            pw, ph = tw * g(1.5, 2.0), th * g(0.3, 0.6)
        pred.append([cx, cy, pw, ph])
        tgt.append([cx, cy, tw, th])
        kinds.append("same_center")
    # near-identical pair (IoU close to 1)
    tx, ty, tw, th = g(3, 17), g(3, 17), g(2, 6), g(2, 6)
    pred.append([tx + 0.03, ty - 0.02, tw * 1.02, th * 0.99])
    tgt.append([tx, ty, tw, th])
    kinds.append("near_identical")
    return r32(torch.tensor(pred, dtype=F64)), r32(torch.tensor(tgt, dtype=F64)), kinds


def _check_no_ties(p, t, margin=1e-3):
    """min/max/clamp have kinks; keep every pair well away from them so gradients are unambiguous."""
    def edges(b):
        return b[:, 0] - b[:, 2] / 2, b[:, 0] + b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 1] + b[:, 3] / 2
    a, b = edges(p), edges(t)
    for i in range(4):
        if ((a[i] - b[i]).abs() < margin).any():
            raise AssertionError("CIoU boxes: tied edge coordinates")
    for lo1, hi1, lo2, hi2 in ((a[0], a[1], b[0], b[1]), (a[2], a[3], b[2], b[3])):
        overlap = torch.minimum(hi1, hi2) - torch.maximum(lo1, lo2)
        if (overlap.abs() < margin).any():
            raise AssertionError("CIoU boxes: overlap exactly at the clamp kink")


def fixtures_ciou(w):
    torch.manual_seed(801)
    pred, tgt, kinds = _ciou_boxes()
    _check_no_ties(pred, tgt)
    go = randn(pred.shape[0])
    for name, detach in (("ciou", True), ("ciou_full_alpha", False)):
        p, t = leaf(pred), leaf(tgt)
        c = bbox_ciou(p, t, detach_alpha=detach)
        (c * go).sum().backward()
        w.save(name, {"pred": p, "target": t, "ciou": c, "grad_output": go,
                      "grad_pred": grad_of(p), "grad_target": grad_of(t)},
               {"xywh": True, "eps": 1e-7, "alpha_detached": detach, "pair_kinds": kinds})


# ----------------------------------------------------------------------------------------------
# 9. dice
# ----------------------------------------------------------------------------------------------
def dice_loss(logits, targets):
    p = torch.sigmoid(logits)
    dims = (0, 2, 3)
    inter = (p * targets).sum(dims)
    psum = p.sum(dims)
    tsum = targets.sum(dims)
    dice = (2 * inter + 1) / (psum + tsum + 1)
    with torch.no_grad():
        included = (tsum > 0) | (p.amax(dims) > 0.5)
    if not included.any():
        return (logits * 0).sum(), included
    return (1 - dice[included]).mean(), included


def make_dice(w, seed, name, predicted_only):
    torch.manual_seed(seed)
    B, C, H, W = 2, 3, 6, 7
    x = randn(B, C, H, W, std=2.0)
    x[:, 2] = uniform(-4.0, -1.5, B, H, W)  # class 2: never predicted (all logits < -1)
    t = torch.bernoulli(torch.full((B, C, H, W), 0.35, dtype=F64))
    t[:, 2] = 0  # class 2 absent
    if predicted_only:
        t[:, 1] = 0  # class 1 absent from targets but predicted (some logits > 0)
        assert x[:, 1].max() > 0.2
    x = leaf(x)
    loss, included = dice_loss(x, t)
    expect = [True, True, False]
    assert included.tolist() == expect, included
    if predicted_only:
        assert t[:, 1].sum() == 0 and torch.sigmoid(x[:, 1]).max() > 0.5
    loss.backward()
    w.save(name, {"logits": x, "targets": t, "loss": loss, "grad_logits": grad_of(x)},
           {"smooth": 1.0, "threshold": 0.5, "included": included.tolist()})


def fixtures_dice(w):
    make_dice(w, 901, "dice", False)
    make_dice(w, 902, "dice_predicted_only", True)


# ----------------------------------------------------------------------------------------------
# 10. end-to-end Adam / AdamW training of a tiny conv net
# ----------------------------------------------------------------------------------------------
class TinyNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 8, 3, stride=1, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(8, eps=1e-3, momentum=0.03)
        self.conv2 = nn.Conv2d(8, 16, 3, stride=2, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(16, eps=1e-3, momentum=0.03)
        self.fc = nn.Linear(16, 2)

    def forward(self, x):
        x = F.silu(self.bn1(self.conv1(x)))
        x = F.silu(self.bn2(self.conv2(x)))
        return self.fc(x.mean((2, 3)))


E2E_ARCH = ("conv1=Conv2d(3,8,k3,s1,p1,no bias) -> bn1=BatchNorm2d(8,eps=1e-3,momentum=0.03) -> SiLU -> "
            "conv2=Conv2d(8,16,k3,s2,p1,no bias) -> bn2=BatchNorm2d(16,eps=1e-3,momentum=0.03) -> SiLU -> "
            "mean over H,W -> fc=Linear(16,2); loss=BCEWithLogits(mean); training mode")


def make_e2e(w, seed, name, adamw, steps=6):
    torch.manual_seed(seed)
    net = TinyNet()  # float32 construction; fc keeps its default init
    with torch.no_grad():
        for conv in (net.conv1, net.conv2):
            nn.init.kaiming_normal_(conv.weight)
        for bn in (net.bn1, net.bn2):
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.normal_(0.0, 0.1)
    net.double()  # exact: every value is a float32 value
    net.train()
    x = r32(torch.rand(4, 3, 12, 12, dtype=F64))
    target = torch.randint(0, 2, (4, 2)).to(F64)
    keys = [k for k in net.state_dict() if not k.endswith("num_batches_tracked")]
    init = {k: v.detach().clone() for k, v in net.state_dict().items() if k in keys}

    if adamw:
        decay_names = ["conv1.weight", "conv2.weight", "fc.weight"]
        named = dict(net.named_parameters())
        other_names = [k for k in named if k not in decay_names]
        groups = [{"params": [named[k] for k in decay_names], "weight_decay": 0.05},
                  {"params": [named[k] for k in other_names], "weight_decay": 0.0}]
        opt = torch.optim.AdamW(groups, lr=0.01, betas=(0.9, 0.999), eps=1e-8)
        params = {"optimizer": "AdamW", "lr": 0.01, "betas": [0.9, 0.999], "eps": 1e-8, "steps": steps,
                  "param_groups": [{"names": decay_names, "weight_decay": 0.05},
                                   {"names": other_names, "weight_decay": 0.0}]}
    else:
        opt = torch.optim.Adam(net.parameters(), lr=0.01, betas=(0.9, 0.999), eps=1e-8, weight_decay=0)
        params = {"optimizer": "Adam", "lr": 0.01, "betas": [0.9, 0.999], "eps": 1e-8, "weight_decay": 0.0,
                  "steps": steps}
    params.update({"architecture": E2E_ARCH, "bn_eps": 1e-3, "bn_momentum": 0.03,
                   "init": "conv: kaiming_normal_ (fan_in, std sqrt(2/fan_in)); bn.weight U(0.5,1.5); "
                           "bn.bias N(0,0.1); fc: nn.Linear default; running stats 0/1; all float32",
                   "dtype": "float64", "batch": "same batch every step"})

    losses = []
    for _ in range(steps):
        opt.zero_grad()
        loss = F.binary_cross_entropy_with_logits(net(x), target)
        losses.append(loss.item())
        loss.backward()
        opt.step()
    final = {k: v.detach().clone() for k, v in net.state_dict().items() if k in keys}
    t = {"x": x, "target": target, "losses": torch.tensor(losses, dtype=F64)}
    t.update({"init." + k: v for k, v in init.items()})
    t.update({"final." + k: v for k, v in final.items()})
    w.save(name, t, params)


def fixtures_e2e(w):
    make_e2e(w, 1001, "e2e_adam", adamw=False)
    make_e2e(w, 1001, "e2e_adam_wd", adamw=True)


# ----------------------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(HERE, "fixtures"), help="output directory")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.set_num_threads(1)
    w = Writer(args.out)
    for fn in (fixtures_conv2d, fixtures_deform, fixtures_bn, fixtures_pool_upsample, fixtures_bce,
               fixtures_ciou, fixtures_dice, fixtures_e2e):
        fn(w)

    # reload every file and compare with what was written
    total = 0
    print("\nsummary:")
    for path, shapes, params in w.written:
        tensors, meta = st_io.load(path)
        # st_io.save passes arrays through np.ascontiguousarray, which promotes 0-d arrays to
        # shape (1,); accept that for scalars (loss) and check every other shape exactly.
        got = {k: tuple(v.shape) for k, v in tensors.items()}
        want = {k: (s if s != () or got.get(k) == () else (1,)) for k, s in shapes.items()}
        assert got == want, (path, got, want)
        shapes = got
        assert all(v.dtype == np.float64 and np.all(np.isfinite(v)) for v in tensors.values()), path
        assert json.loads(meta["params"]) == json.loads(json.dumps(params, sort_keys=True)), path
        size = os.path.getsize(path)
        total += size
        print(f"  {os.path.basename(path):45s} {size:8d} bytes  "
              + ", ".join(f"{k}{list(s)}" for k, s in sorted(shapes.items())))
    print(f"  {len(w.written)} files, total {total} bytes")
    if total > 1_500_000:
        raise SystemExit("fixtures exceed the 1.5 MB budget")


if __name__ == "__main__":
    main()
