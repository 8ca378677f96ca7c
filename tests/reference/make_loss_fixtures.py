#!/usr/bin/python3
"""Generate the PyTorch reference fixtures for AeroLite's training losses (SPEC section 2).

Run from the repository root with Debian's PyTorch (torch 1.13):

    /usr/bin/python3 tests/reference/make_loss_fixtures.py [--out DIR]

Writes tests/reference/fixtures/loss_*.safetensors (see the "Loss fixtures" section of
tests/reference/README.md). Conventions are those of make_fixtures.py: fixed seeds, every random
input rounded to float32, all computations in float64, every tensor stored as float64, parameters
as a JSON string under the metadata key "params". The CIoU, focal-BCE and Dice definitions are
imported from make_fixtures.py (already validated against their own fixtures).

Detection loss: a port of YOLOv5 v7.0 utils/loss.py ComputeLoss (build_targets + __call__) with
the SPEC's settings, on raw head outputs in AeroLite's layout (B, na*(5+nc), ny, nx). Self-check:
an independent per-target loop implementation must reproduce the target assignment exactly and the
losses and gradients to 1e-12.

Segmentation loss: 0.5*Dice + 0.25*weighted BCE + 0.25*focal BCE (gamma 2). Self-check: an
independent numpy recomputation of the value and central finite differences of the gradient.
"""
import argparse
import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import st_io  # noqa: E402
from make_fixtures import bbox_ciou, dice_loss, focal_bce, r32  # noqa: E402

F64 = torch.float64
BUDGET = 400_000  # bytes for all loss_* files (the basic detection case alone is 258 KB in float64)


# ----------------------------------------------------------------------------------------------
# writer
# ----------------------------------------------------------------------------------------------
class Writer:
    def __init__(self, out_dir):
        self.out_dir = out_dir
        self.written = []  # (path, {name: shape}, params)

    def save(self, name, tensors, params):
        arrays = {}
        for k, v in tensors.items():
            a = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
            a = np.asarray(a, dtype=np.float64)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: tensor {k} is not finite")
            arrays[k] = a
        meta = {"params": json.dumps(params, sort_keys=True),
                "generator": "tests/reference/make_loss_fixtures.py",
                "torch": torch.__version__}
        path = os.path.join(self.out_dir, name + ".safetensors")
        st_io.save(path, arrays, meta)
        self.written.append((path, {k: tuple(a.shape) for k, a in arrays.items()}, params))
        print(f"wrote {path} ({os.path.getsize(path)} bytes)")


def check_close(what, a, b, tol):
    a, b = torch.as_tensor(a, dtype=F64), torch.as_tensor(b, dtype=F64)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    err = (a - b).abs().max().item() if a.numel() else 0.0
    scale = max(1.0, b.abs().max().item() if b.numel() else 0.0)
    if not err <= tol * scale:
        raise AssertionError(f"self-check failed: {what}: max abs err {err:g}")
    return err


# ----------------------------------------------------------------------------------------------
# detection: configuration
# ----------------------------------------------------------------------------------------------
ANCHORS_PX = [[(10, 13), (16, 30), (33, 23)],
              [(30, 61), (62, 45), (59, 119)],
              [(116, 90), (156, 198), (373, 326)]]
STRIDES = [8, 16, 32]
NL, NA = 3, 3
ANCHOR_T = 4.0
BALANCE = [4.0, 1.0, 0.4]
OBJ_GAMMA, CLS_GAMMA, FL_ALPHA = 1.5, 1.5, 0.25
OFFSETS = [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)]  # (x, y), multiplied by g = 0.5
G = 0.5


class DetCfg:
    def __init__(self, nc, imgsz, image_hw, batch):
        self.nc, self.imgsz, self.image_hw, self.batch = nc, imgsz, tuple(image_hw), batch
        self.no = 5 + nc
        self.shapes = [(image_hw[0] // s, image_hw[1] // s) for s in STRIDES]  # (ny, nx)
        # anchors in grid units of their level, as ComputeLoss uses them (Model: anchors /= stride)
        self.anchors = [torch.tensor(a, dtype=F64) / s for a, s in zip(ANCHORS_PX, STRIDES)]
        # YOLOv5 train.py: hyp['box'] *= 3/nl; hyp['cls'] *= nc/80*3/nl; hyp['obj'] *= (imgsz/640)^2*3/nl
        self.box_gain = 0.05 * (3 / NL)
        self.cls_gain = 0.5 * (nc / 80 * 3 / NL)
        self.obj_gain = 1.0 * ((imgsz / 640) ** 2 * 3 / NL)

    def params(self):
        return {"imgsz": self.imgsz, "image_hw": list(self.image_hw), "nc": self.nc, "batch": self.batch,
                "na": NA, "nl": NL, "anchors": [[list(a) for a in lvl] for lvl in ANCHORS_PX],
                "anchors_grid": [self.anchors[i].tolist() for i in range(NL)],
                "strides": STRIDES, "map_shapes": [list(s) for s in self.shapes], "anchor_t": ANCHOR_T,
                "balance": BALANCE, "offset_g": G, "offsets": [list(o) for o in OFFSETS],
                "gains": {"box": self.box_gain, "obj": self.obj_gain, "cls": self.cls_gain},
                "gains_base": {"box": 0.05, "obj": 1.0, "cls": 0.5},
                "gamma": OBJ_GAMMA, "alpha": FL_ALPHA, "label_smoothing": 0.0, "gr": 1.0,
                "ciou_eps": 1e-7, "p_layout": "p.<i>: (B, na*(5+nc), ny, nx), channel a*(5+nc)+j, "
                                              "j = x,y,w,h,obj,cls0..",
                "targets_layout": "(M,6): image, class, cx, cy, w, h normalised to [0,1]",
                "total": "(box + obj + cls) * batch"}


def to_yolo(p_raw, cfg):
    """(B, na*(5+nc), ny, nx) -> (B, na, ny, nx, 5+nc), YOLOv5's Detect output layout."""
    B, _, ny, nx = p_raw.shape
    return p_raw.view(B, NA, cfg.no, ny, nx).permute(0, 1, 3, 4, 2)


# ----------------------------------------------------------------------------------------------
# detection: port of YOLOv5 v7.0 ComputeLoss
# ----------------------------------------------------------------------------------------------
def build_targets(p, targets, cfg):
    na, nt = NA, targets.shape[0]
    tcls, tbox, indices, anch = [], [], [], []
    gain = torch.ones(7, dtype=F64)
    ai = torch.arange(na, dtype=F64).view(na, 1).repeat(1, nt)
    targets = torch.cat((targets.repeat(na, 1, 1), ai[..., None]), 2)  # (na, nt, 7)
    off = torch.tensor(OFFSETS, dtype=F64) * G
    for i in range(NL):
        anchors, shape = cfg.anchors[i], p[i].shape
        gain[2:6] = torch.tensor(shape)[[3, 2, 3, 2]]  # xyxy gain
        t = targets * gain
        if nt:
            r = t[..., 4:6] / anchors[:, None]
            j = torch.max(r, 1 / r).max(2)[0] < ANCHOR_T
            t = t[j]
            gxy = t[:, 2:4]
            gxi = gain[[2, 3]] - gxy
            j, k = ((gxy % 1 < G) & (gxy > 1)).T
            l, m = ((gxi % 1 < G) & (gxi > 1)).T
            j = torch.stack((torch.ones_like(j), j, k, l, m))
            t = t.repeat((5, 1, 1))[j]
            offsets = (torch.zeros_like(gxy)[None] + off[:, None])[j]
        else:
            t = targets[0]
            offsets = 0
        bc, gxy, gwh, a = t.chunk(4, 1)
        a, (b, c) = a.long().view(-1), bc.long().T
        gij = (gxy - offsets).long()
        gi, gj = gij.T  # views of gij: the in-place clamps below also change gij, hence tbox
        indices.append((b, a, gj.clamp_(0, shape[2] - 1), gi.clamp_(0, shape[3] - 1)))
        tbox.append(torch.cat((gxy - gij, gwh), 1))
        anch.append(anchors[a])
        tcls.append(c)
    return tcls, tbox, indices, anch


def compute_loss(p_raw, targets, cfg):
    p = [to_yolo(x, cfg) for x in p_raw]
    lcls = torch.zeros(1, dtype=F64)
    lbox = torch.zeros(1, dtype=F64)
    lobj = torch.zeros(1, dtype=F64)
    tcls, tbox, indices, anchors = build_targets(p, targets, cfg)
    tobjs = []
    for i, pi in enumerate(p):
        b, a, gj, gi = indices[i]
        tobj = torch.zeros(pi.shape[:4], dtype=pi.dtype)
        n = b.shape[0]
        if n:
            pxy, pwh, _, pcls = pi[b, a, gj, gi].split((2, 2, 1, cfg.nc), 1)
            pxy = pxy.sigmoid() * 2 - 0.5
            pwh = (pwh.sigmoid() * 2) ** 2 * anchors[i]
            pbox = torch.cat((pxy, pwh), 1)
            iou = bbox_ciou(pbox, tbox[i])  # (n,), alpha under no_grad
            lbox += (1.0 - iou).mean()
            iou = iou.detach().clamp(0).type(tobj.dtype)
            tobj[b, a, gj, gi] = iou  # duplicates: CPU index_put keeps the last write (checked)
            if cfg.nc > 1:
                t = torch.full_like(pcls, 0.0)
                t[range(n), tcls[i]] = 1.0
                lcls += focal_bce(pcls, t, CLS_GAMMA, FL_ALPHA)
        tobjs.append(tobj)
        lobj += focal_bce(pi[..., 4], tobj, OBJ_GAMMA, FL_ALPHA) * BALANCE[i]
    lbox *= cfg.box_gain
    lobj *= cfg.obj_gain
    lcls *= cfg.cls_gain
    bs = p[0].shape[0]
    total = (lbox + lobj + lcls) * bs
    match = {"tcls": tcls, "tbox": tbox, "indices": indices, "anchors": anchors, "tobj": tobjs}
    return total[0], lbox[0], lobj[0], lcls[0], match


# ----------------------------------------------------------------------------------------------
# detection: independent per-target loop implementation (self-check)
# ----------------------------------------------------------------------------------------------
def _frac(v):
    return v - math.floor(v)


def assign_loop(targets, cfg):
    """Per level: list of (b, a, gj, gi, tbox(4), cls, anchor(2), target index, offset index) in
    YOLOv5's order (offset-major, then anchor, then target)."""
    out = []
    rows = targets.tolist()
    for i in range(NL):
        ny, nx = cfg.shapes[i]
        entries = []
        for k, (ox, oy) in enumerate(OFFSETS):
            for a in range(NA):
                aw, ah = cfg.anchors[i][a].tolist()
                for ti, (b, c, cx, cy, w, h) in enumerate(rows):
                    gx, gy, gw, gh = cx * nx, cy * ny, w * nx, h * ny
                    if not max(gw / aw, aw / gw, gh / ah, ah / gh) < ANCHOR_T:
                        continue
                    ix, iy = nx - gx, ny - gy  # distance to the right / bottom border
                    use = [True,
                           _frac(gx) < G and gx > 1,   # (1,0): cell to the left
                           _frac(gy) < G and gy > 1,   # (0,1): cell above
                           _frac(ix) < G and ix > 1,   # (-1,0): cell to the right
                           _frac(iy) < G and iy > 1][k]  # (0,-1): cell below
                    if not use:
                        continue
                    cxi = int(gx - G * ox)  # truncation toward zero (= .long()), all >= 0 here
                    cyi = int(gy - G * oy)
                    cxi = min(max(cxi, 0), nx - 1)
                    cyi = min(max(cyi, 0), ny - 1)
                    entries.append((int(b), a, cyi, cxi, (gx - cxi, gy - cyi, gw, gh), int(c), (aw, ah), ti, k))
        out.append(entries)
    return out


def _ciou_one(pb, tb, eps=1e-7):
    """CIoU of one predicted box (0-d tensors) against one target box (floats), xywh."""
    px, py, pw, ph = pb
    tx, ty, tw, th = (torch.tensor(v, dtype=F64) for v in tb)
    pl, pr, pt, pbm = px - pw / 2, px + pw / 2, py - ph / 2, py + ph / 2
    tl, tr, tt, tbm = tx - tw / 2, tx + tw / 2, ty - th / 2, ty + th / 2
    iw = torch.relu(torch.minimum(pr, tr) - torch.maximum(pl, tl))
    ih = torch.relu(torch.minimum(pbm, tbm) - torch.maximum(pt, tt))
    inter = iw * ih
    iou = inter / (pw * ph + tw * th - inter + eps)
    diag2 = (torch.maximum(pr, tr) - torch.minimum(pl, tl)) ** 2 + \
            (torch.maximum(pbm, tbm) - torch.minimum(pt, tt)) ** 2 + eps
    dist2 = (px - tx) ** 2 + (py - ty) ** 2
    v = 4 / math.pi ** 2 * (torch.atan(tw / th) - torch.atan(pw / ph)) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + 1 + eps)
    return iou - dist2 / diag2 - alpha * v


def _focal_elem(x, t, gamma, alpha):
    bce = x.clamp(min=0) - x * t + torch.log1p(torch.exp(-x.abs()))
    s = torch.sigmoid(x)
    pt = t * s + (1 - t) * (1 - s)
    return bce * (t * alpha + (1 - t) * (1 - alpha)) * (1 - pt) ** gamma


def compute_loss_loop(p_raw, targets, cfg):
    assign = assign_loop(targets, cfg)
    no, nc = cfg.no, cfg.nc
    lbox = lobj = lcls = torch.zeros((), dtype=F64)
    cious = []
    for i, entries in enumerate(assign):
        P = p_raw[i]
        B, _, ny, nx = P.shape
        tobj = {}
        box_terms, cls_terms = [], []
        cious.append([])
        for (b, a, gj, gi, tb, c, (aw, ah), _, _) in entries:
            ch = a * no
            sx, sy, sw, sh = (torch.sigmoid(P[b, ch + j, gj, gi]) for j in range(4))
            pb = (2 * sx - 0.5, 2 * sy - 0.5, 4 * sw * sw * aw, 4 * sh * sh * ah)
            ciou = _ciou_one(pb, tb)
            box_terms.append(1 - ciou)
            cious[-1].append(ciou.item())
            tobj[(b, a, gj, gi)] = max(ciou.item(), 0.0)  # sequential: the last write wins
            if nc > 1:
                for q in range(nc):
                    x = P[b, ch + 5 + q, gj, gi]
                    cls_terms.append(_focal_elem(x, torch.tensor(float(q == c), dtype=F64),
                                                 CLS_GAMMA, FL_ALPHA))
        if box_terms:
            lbox = lbox + torch.stack(box_terms).sum() / len(box_terms)
        if cls_terms:
            lcls = lcls + torch.stack(cls_terms).sum() / len(cls_terms)
        T = torch.zeros(B, NA, ny, nx, dtype=F64)
        for (b, a, gj, gi), v in tobj.items():
            T[b, a, gj, gi] = v
        X = torch.stack([P[:, a * no + 4] for a in range(NA)], 1)  # (B, na, ny, nx)
        lobj = lobj + BALANCE[i] * _focal_elem(X, T, OBJ_GAMMA, FL_ALPHA).sum() / X.numel()
    lbox, lobj, lcls = lbox * cfg.box_gain, lobj * cfg.obj_gain, lcls * cfg.cls_gain
    return (lbox + lobj + lcls) * p_raw[0].shape[0], lbox, lobj, lcls, assign, cious


# ----------------------------------------------------------------------------------------------
# detection: fixtures
# ----------------------------------------------------------------------------------------------
def _px_targets(rows, image_hw):
    """rows of (image, class, x, y, w, h) in pixels -> (M, 6) normalised, float32-rounded."""
    H, W = image_hw
    t = torch.tensor([[b, c, x / W, y / H, w / W, h / H] for (b, c, x, y, w, h) in rows],
                     dtype=F64).view(-1, 6)
    return r32(t)


def _check_margins(targets, cfg, exact=(), margin=0.01):
    """Keep every selection decision well away from its threshold (float32 implementations must
    take the same branch). `exact`: target indices whose coordinates are intentionally exact
    integers / borders (exact in float32 too)."""
    for ti, (b, c, cx, cy, w, h) in enumerate(targets.tolist()):
        for i in range(NL):
            ny, nx = cfg.shapes[i]
            gw, gh = w * nx, h * ny
            for a in range(NA):
                aw, ah = cfg.anchors[i][a].tolist()
                r = max(gw / aw, aw / gw, gh / ah, ah / gh)
                assert abs(r - ANCHOR_T) > 1e-2, (ti, i, a, r)
            if ti in exact:
                continue
            for g, n in ((cx * nx, nx), (cy * ny, ny)):
                for v in (g, n - g):
                    f = _frac(v)
                    assert min(f, 1 - f, abs(f - G)) > margin, (ti, i, v)
                    assert abs(v - 1) > margin, (ti, i, v)


def _check_box_kinks(p_raw, match, cfg, margin=1e-4):
    """min/max/clamp in CIoU: every predicted/target edge pair differs by at least `margin`
    and no overlap is within `margin` of 0. Returns the smallest gap."""
    p = [to_yolo(x, cfg).detach() for x in p_raw]
    gap = float("inf")
    for i in range(NL):
        b, a, gj, gi = match["indices"][i]
        if not b.numel():
            continue
        ps = p[i][b, a, gj, gi]
        pxy = ps[:, :2].sigmoid() * 2 - 0.5
        pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * match["anchors"][i]
        tb = match["tbox"][i]
        for d in range(2):
            p1, p2 = pxy[:, d] - pwh[:, d] / 2, pxy[:, d] + pwh[:, d] / 2
            t1, t2 = tb[:, d] - tb[:, d + 2] / 2, tb[:, d] + tb[:, d + 2] / 2
            ov = torch.minimum(p2, t2) - torch.maximum(p1, t1)
            g = min((p1 - t1).abs().min().item(), (p2 - t2).abs().min().item(), ov.abs().min().item())
            gap = min(gap, g)
    assert gap > margin, f"CIoU kink too close: {gap:g}"
    return gap


def _describe(targets, cfg, match):
    lines = []
    for ti, (b, c, cx, cy, w, h) in enumerate(targets.tolist()):
        H, W = cfg.image_hw
        desc = []
        for i in range(NL):
            ny, nx = cfg.shapes[i]
            gx, gy = cx * nx, cy * ny
            desc.append(f"P{i + 3} g=({gx:.3f},{gy:.3f})")
        lines.append(f"    t{ti}: img {int(b)} cls {int(c)} px=({cx * W:.2f},{cy * H:.2f},{w * W:.1f},{h * H:.1f}) "
                     + " ".join(desc))
    return lines


def _duplicates(match, level):
    b, a, gj, gi = (x.tolist() for x in match["indices"][level])
    keys = list(zip(b, a, gj, gi))
    seen = {}
    for n, k in enumerate(keys):
        seen.setdefault(k, []).append(n)
    return {k: v for k, v in seen.items() if len(v) > 1}


def make_det(w, seed, name, cfg, rows, exact=(), expect=None):
    torch.manual_seed(seed)
    B = cfg.batch
    targets = _px_targets(rows, cfg.image_hw)
    _check_margins(targets, cfg, exact)
    p_in = [r32(torch.randn(B, NA * cfg.no, ny, nx, dtype=F64) * 1.5) for (ny, nx) in cfg.shapes]

    leaves = [x.clone().requires_grad_(True) for x in p_in]
    total, lbox, lobj, lcls, match = compute_loss(leaves, targets, cfg)
    total.backward()
    grads = [x.grad.detach().clone() for x in leaves]

    # --- self-check 1: independent per-target loop implementation
    leaves2 = [x.clone().requires_grad_(True) for x in p_in]
    total2, lbox2, lobj2, lcls2, assign, cious = compute_loss_loop(leaves2, targets, cfg)
    total2.backward()
    for i in range(NL):
        b, a, gj, gi = match["indices"][i]
        ent = assign[i]
        got = [(int(b[n]), int(a[n]), int(gj[n]), int(gi[n]), int(match["tcls"][i][n])) for n in range(len(b))]
        assert got == [(e[0], e[1], e[2], e[3], e[5]) for e in ent], f"{name}: level {i} assignment differs"
        check_close(f"{name} tbox.{i}", match["tbox"][i], torch.tensor([e[4] for e in ent], dtype=F64).view(-1, 4), 0)
        check_close(f"{name} anchor.{i}", match["anchors"][i],
                    torch.tensor([e[6] for e in ent], dtype=F64).view(-1, 2), 0)
    for lbl, x1, x2 in (("total", total, total2), ("box", lbox, lbox2), ("obj", lobj, lobj2), ("cls", lcls, lcls2)):
        check_close(f"{name} loss.{lbl}", x1.detach(), x2.detach(), 1e-12)
    gerr = max(check_close(f"{name} grad.p.{i}", grads[i], leaves2[i].grad, 1e-12) for i in range(NL))

    # --- self-check 2: the duplicate-index rule really is "last write wins" here
    dup_info = []
    for i in range(NL):
        for k, ns in _duplicates(match, i).items():
            vals = [max(cious[i][n], 0.0) for n in ns]  # clamped CIoU of each writer, in order
            assert abs(match["tobj"][i][k].item() - vals[-1]) < 1e-15, (name, i, k, vals)
            dup_info.append({"level": i, "b_a_gj_gi": list(k), "entries": ns,
                             "targets": [assign[i][n][7] for n in ns], "offsets": [assign[i][n][8] for n in ns],
                             "clamped_ciou": vals, "differ": max(vals) - min(vals) > 1e-9})
    if expect:
        expect(cfg, assign, cious, dup_info)
    gap = _check_box_kinks(p_in, match, cfg)
    for i in range(NL):
        gv = grads[i].view(B, NA, cfg.no, *cfg.shapes[i])
        assert (gv[:, :, 4] != 0).all()  # objectness: every element has a (non-zero) gradient
        if not targets.shape[0]:
            assert (gv[:, :, :4] == 0).all() and (gv[:, :, 5:] == 0).all()
        if cfg.nc == 1:
            assert (gv[:, :, 5:] == 0).all() and lcls.item() == 0.0

    t = {"targets": targets, "loss.total": total, "loss.box": lbox, "loss.obj": lobj, "loss.cls": lcls}
    for i in range(NL):
        b, a, gj, gi = match["indices"][i]
        t[f"p.{i}"] = p_in[i]
        t[f"grad.p.{i}"] = grads[i]
        t[f"match.{i}.b"] = b.to(F64)
        t[f"match.{i}.a"] = a.to(F64)
        t[f"match.{i}.gj"] = gj.to(F64)
        t[f"match.{i}.gi"] = gi.to(F64)
        t[f"match.{i}.tbox"] = match["tbox"][i].view(-1, 4)
        t[f"match.{i}.tcls"] = match["tcls"][i].to(F64)
        t[f"match.{i}.anchor"] = match["anchors"][i].view(-1, 2)
    params = cfg.params()
    params.update({"seed": seed, "num_targets": int(targets.shape[0]),
                   "matches_per_level": [int(match["indices"][i][0].numel()) for i in range(NL)],
                   "duplicates": dup_info, "min_ciou_kink_gap": gap if math.isfinite(gap) else None})
    print(f"  {name}: total {total.item():.12g} box {lbox.item():.12g} obj {lobj.item():.12g} "
          f"cls {lcls.item():.12g}; matches {params['matches_per_level']}; loop check grad err {gerr:.2e}")
    for line in _describe(targets, cfg, match):
        print(line)
    for d in dup_info:
        print(f"    duplicate P{d['level'] + 3} (b,a,gj,gi)={tuple(d['b_a_gj_gi'])} entries {d['entries']} "
              f"ciou {['%.6f' % v for v in d['clamped_ciou']]}")
    w.save(name, t, params)


# targets in pixels: (image, class, x, y, w, h) on a 128x128 image; comments give P3 grid coords
BASIC_ROWS = [
    (0, 0, 43.76, 58.4, 20, 28),    # t0  P3 gx 5.47 (frac < .5: left cell), gy 7.30 (up)
    (1, 1, 73.6, 34.4, 14, 18),     # t1  P3 cell (9,4) ...
    (0, 1, 44.24, 23.2, 30, 24),    # t2  P3 gx 5.53 (frac > .5: right cell), gy 2.90 (down)
    (1, 2, 77.6, 38.4, 12, 20),     # t3  ... same P3 cell (9,4) and P4 cell (4,2), same anchors as t1
    (0, 2, 3.0, 70.0, 9, 12),       # t4  left border: gx 0.375 < 1, frac < .5 but no left cell; gy 8.75: down
    (0, 1, 125.0, 3.0, 10, 8),      # t5  right/top border: gxi 0.375 < 1, gy 0.375 < 1: only its own cell
    (1, 0, 101.1, 99.3, 3, 3),      # t6  tiny: rejected by every anchor at every level
    (1, 0, 90.3, 50.9, 5, 6),       # t7  small: only P3 anchor 0
    (0, 0, 62.6, 66.2, 118, 100),   # t8  huge: no P3 anchor, all of P4 and P5
    (1, 1, 64.5, 63.3, 126, 124),   # t9  huge: P4 anchors 1,2 only, all of P5
    (1, 2, 50.3, 64.0, 24, 16),     # t10 cy = 0.5 exactly: gy integer -> both up and down cells
    (0, 2, 128.0, 90.7, 12, 10),    # t11 cx = 1.0 exactly: gx = nx -> gi clamped to nx-1
    (1, 0, 30.1, 110.6, 40, 60),    # t12
]


def _expect_basic(cfg, assign, cious, dup_info):
    """Coverage of the basic case (uses the loop assignment, which carries target/offset ids)."""
    def ents(ti, level=None):
        return [(lvl, e) for lvl in range(NL) for e in assign[lvl] if e[7] == ti and level in (None, lvl)]
    assert not ents(6), "t6 (3x3 px) must be rejected everywhere"
    assert {(l, e[1]) for l, e in ents(7)} == {(0, 0)}, "t7: only P3 anchor 0"
    assert {(l, e[1]) for l, e in ents(8)} == {(1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)}
    assert {(l, e[1]) for l, e in ents(9)} == {(1, 1), (1, 2), (2, 0), (2, 1), (2, 2)}
    assert {e[8] for _, e in ents(0, 0)} == {0, 1, 2} and {e[8] for _, e in ents(2, 0)} == {0, 3, 4}
    assert {e[8] for _, e in ents(4, 0)} == {0, 4}, "t4: gx < 1 blocks the left cell (frac .375)"
    assert {e[8] for _, e in ents(5, 0)} == {0}, "t5: gxi < 1 blocks the right cell, gy < 1 the upper"
    assert {lvl for lvl, _ in ents(10)} == {0, 1}
    for lvl in (0, 1):
        assert {e[8] for _, e in ents(10, lvl)} >= {0, 2, 4}, "t10: integer gy selects up and down"
        nx = cfg.shapes[lvl][1]
        for _, e in ents(11, lvl):
            assert e[3] == nx - 1 and e[4][0] == 1.0, "t11: gi clamped to nx-1, tbox x = gx - clamped gi"
    assert any(d["differ"] and d["level"] == 0 and d["b_a_gj_gi"][0] == 1 and d["b_a_gj_gi"][2:] == [4, 9]
               and set(d["targets"]) == {1, 3} for d in dup_info), "t1/t3 duplicate at P3 cell (9,4)"
    assert any(c < 0 for lvl in cious for c in lvl), "want at least one negative CIoU (tobj clamp)"


def fixtures_det(w):
    cfg = DetCfg(nc=3, imgsz=128, image_hw=(128, 128), batch=2)
    make_det(w, 1101, "loss_det_basic", cfg, BASIC_ROWS, exact=(10, 11), expect=_expect_basic)
    # no targets: only the objectness loss (all-zero targets) is non-zero
    cfg = DetCfg(nc=3, imgsz=32, image_hw=(32, 32), batch=2)
    make_det(w, 1102, "loss_det_empty", cfg, [])
    # nc = 1 on a rectangular 64x96 (H x W) image, imgsz 96: maps 8x12, 4x6, 2x3
    cfg = DetCfg(nc=1, imgsz=96, image_hw=(64, 96), batch=1)
    rows = [(0, 0, 20.3, 12.9, 14, 20), (0, 0, 61.9, 40.2, 38, 30), (0, 0, 90.5, 58.7, 8, 9),
            (0, 0, 47.2, 29.6, 70, 56), (0, 0, 5.2, 33.4, 20, 12)]
    make_det(w, 1103, "loss_det_nc1", cfg, rows)


# ----------------------------------------------------------------------------------------------
# segmentation
# ----------------------------------------------------------------------------------------------
SEG_W = {"dice": 0.5, "wbce": 0.25, "focal": 0.25}
SEG_GAMMA, SEG_ALPHA = 2.0, 0.25


def seg_loss(logits, masks):
    B, C, H, W = logits.shape
    dice, included = dice_loss(logits, masks)
    n = B * H * W
    npos = masks.sum((0, 2, 3))
    nneg = n - npos
    wpos = torch.where(npos > 0, n / (2 * npos.clamp(min=1)), torch.zeros_like(npos))
    wneg = torch.where(nneg > 0, n / (2 * nneg.clamp(min=1)), torch.zeros_like(nneg))
    wt = masks * wpos.view(1, C, 1, 1) + (1 - masks) * wneg.view(1, C, 1, 1)
    wbce = (F.binary_cross_entropy_with_logits(logits, masks, reduction="none") * wt).mean()
    focal = focal_bce(logits, masks, SEG_GAMMA, SEG_ALPHA)
    total = SEG_W["dice"] * dice + SEG_W["wbce"] * wbce + SEG_W["focal"] * focal
    return total, dice, wbce, focal, included, wpos, wneg


def seg_loss_numpy(x, t):
    """Independent float64 numpy value of the segmentation loss."""
    B, C, H, W = x.shape
    p = 1 / (1 + np.exp(-x))
    bce = np.maximum(x, 0) - x * t + np.log1p(np.exp(-np.abs(x)))
    dices, wsum = [], 0.0
    for c in range(C):
        pc, tc = p[:, c], t[:, c]
        if tc.sum() > 0 or pc.max() > 0.5:
            dices.append(1 - (2 * (pc * tc).sum() + 1) / (pc.sum() + tc.sum() + 1))
        npos = tc.sum()
        nneg = tc.size - npos
        wp = tc.size / (2 * npos) if npos else 0.0
        wn = tc.size / (2 * nneg) if nneg else 0.0
        wsum += (bce[:, c] * np.where(tc > 0, wp, wn)).sum()
    dice = float(np.mean(dices)) if dices else 0.0
    wbce = wsum / x.size
    pt = np.where(t > 0, p, 1 - p)
    focal = (bce * np.where(t > 0, SEG_ALPHA, 1 - SEG_ALPHA) * (1 - pt) ** SEG_GAMMA).mean()
    return 0.5 * dice + 0.25 * wbce + 0.25 * focal, dice, wbce, focal


def _blobs(B, C, H, W, classes):
    """Random elliptic blobs (1-3 per image and class) for the listed classes."""
    m = torch.zeros(B, C, H, W, dtype=F64)
    yy = torch.arange(H, dtype=F64).view(H, 1) + 0.5
    xx = torch.arange(W, dtype=F64).view(1, W) + 0.5
    for b in range(B):
        for c in classes:
            for _ in range(int(torch.randint(1, 4, ()).item())):
                cy, cx = torch.rand(2, dtype=F64) * torch.tensor([H, W], dtype=F64)
                ry, rx = 1.0 + torch.rand(2, dtype=F64) * (min(H, W) / 4)
                m[b, c] = torch.maximum(m[b, c], ((((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2) <= 1).to(F64))
    return m


def make_seg(w, seed, name, shape, absent):
    torch.manual_seed(seed)
    B, C, H, W = shape
    present = [c for c in range(C) if not absent or c == 0]
    masks = _blobs(B, C, H, W, present)
    x = r32(torch.randn(B, C, H, W, dtype=F64) * 1.5 + (2 * masks - 1) * 0.75)
    if absent:
        x[:, 2] = r32(torch.rand(B, H, W, dtype=F64) * -2.5 - 1.5)  # class 2: all logits in (-4, -1.5)
    x = x.clone().requires_grad_(True)
    total, dice, wbce, focal, included, wpos, wneg = seg_loss(x, masks)
    total.backward()
    grad = x.grad.detach().clone()

    # expected class situation, well away from the inclusion threshold (logit 0)
    tsum = masks.sum((0, 2, 3))
    xmax = x.detach().amax((0, 2, 3))
    assert (xmax.abs() > 0.2).all()
    if absent:
        assert tsum[0] > 0 and tsum[1] == 0 and tsum[2] == 0 and xmax[1] > 0.2 and xmax[2] < -1
        assert included.tolist() == [True, True, False]
        assert (grad[:, 2] != 0).all()  # wbce + focal still give class 2 a gradient
    else:
        assert (tsum > 0).all() and (tsum < B * H * W).all() and included.all()
    # self-check: numpy value and finite differences
    ref = seg_loss_numpy(x.detach().numpy(), masks.numpy())
    for lbl, a, r in zip(("total", "dice", "wbce", "focal"), (total, dice, wbce, focal), ref):
        check_close(f"{name} {lbl}", a.detach(), torch.tensor(r, dtype=F64), 1e-12)
    g = torch.Generator().manual_seed(seed)
    flat = torch.randperm(x.numel(), generator=g)[:24].tolist() + [x.numel() - 1]
    h = 1e-6
    for idx in flat:
        xp, xm = x.detach().clone().view(-1), x.detach().clone().view(-1)
        xp[idx] += h
        xm[idx] -= h
        fd = (seg_loss_numpy(xp.view(shape).numpy(), masks.numpy())[0]
              - seg_loss_numpy(xm.view(shape).numpy(), masks.numpy())[0]) / (2 * h)
        assert abs(fd - grad.view(-1)[idx].item()) < 1e-8, (name, idx, fd, grad.view(-1)[idx].item())

    params = {"shape": list(shape), "weights": SEG_W, "dice_smooth": 1.0, "dice_threshold": 0.5,
              "focal_gamma": SEG_GAMMA, "focal_alpha": SEG_ALPHA, "included": included.tolist(),
              "mask_pixels_per_class": tsum.tolist(), "wbce_w_pos": wpos.tolist(), "wbce_w_neg": wneg.tolist(),
              "seed": seed, "note": "seg.total is L_seg (no batch-size factor, no lambda_seg)"}
    print(f"  {name}: total {total.item():.12g} dice {dice.item():.12g} wbce {wbce.item():.12g} "
          f"focal {focal.item():.12g}; included {included.tolist()} mask px {tsum.tolist()}")
    w.save(name, {"seg.logits": x, "seg.masks": masks, "seg.dice": dice, "seg.wbce": wbce,
                  "seg.focal": focal, "seg.total": total, "grad.seg.logits": grad}, params)


def fixtures_seg(w):
    make_seg(w, 1201, "loss_seg_basic", (2, 3, 16, 16), absent=False)
    make_seg(w, 1202, "loss_seg_absent_class", (2, 3, 8, 10), absent=True)


# ----------------------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(HERE, "fixtures"), help="output directory")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.set_num_threads(1)

    # the duplicate-index rule of this torch build (CPU index_put_, accumulate=False)
    z = torch.zeros(4, dtype=F64)
    z[torch.tensor([1, 2, 1, 1])] = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=F64)
    assert z.tolist() == [0.0, 4.0, 2.0, 0.0], f"index_put duplicate rule is not last-write-wins: {z}"

    w = Writer(args.out)
    fixtures_det(w)
    fixtures_seg(w)

    total = 0
    print("\nsummary:")
    for path, shapes, params in w.written:
        tensors, meta = st_io.load(path)
        got = {k: tuple(v.shape) for k, v in tensors.items()}
        assert got == shapes, (path, got, shapes)
        assert all(v.dtype == np.float64 and np.all(np.isfinite(v)) for v in tensors.values()), path
        assert json.loads(meta["params"]) == json.loads(json.dumps(params, sort_keys=True)), path
        size = os.path.getsize(path)
        total += size
        print(f"  {os.path.basename(path):36s} {size:8d} bytes  "
              + ", ".join(f"{k}{list(s)}" for k, s in sorted(shapes.items())))
    print(f"  {len(w.written)} files, total {total} bytes")
    if total > BUDGET:
        raise SystemExit(f"loss fixtures exceed the {BUDGET} byte budget")


if __name__ == "__main__":
    main()
