#!/usr/bin/env python3
"""foreign_render.py -- an independent second renderer of nadir drone landing frames (issue-17 proxy).

What it is for
    The model is trained on aerolite-synth. To estimate how it does on scenes "drawn by a renderer the
    simulator has never seen", this script renders landing scenes with its own, independently written
    code (camera, scene layout, procedural textures, shading, shadows, sensor model). It is a test-only
    proxy for the issue-17 "other renderer" check: never use its output for training or model selection.

        python3 scripts/foreign_render.py --out DIR --n 400 --seed 7 [--size 640] [--preview PNG]
        python3 scripts/foreign_render.py --check [--seed S] [--out DIR]

    writes DIR/images/000000.jpg ... and DIR/annotations.json (COCO instances; categories 1 Nest,
    2 QRcode, 3 House). --preview PNG: the first 6 frames in a 3x2 mosaic with the label polygons drawn.
    --check: renders 20 frames with a per-instance id buffer and checks every label against the drawn
    pixels (IoU >= 0.95 for instances >= 200 px); exits 1 on a failure. Frame i depends only on
    (--seed, i). Needs numpy, PIL and qrcode (Debian python3-numpy, python3-pil, python3-qrcode).

How it renders
    Objects are convex planar faces (tree canopies: ellipsoids) in a world frame in metres (z up, ground
    z = 0). One pinhole camera (35-50 deg horizontal field of view, 2-40 m above the ground, within ~8 deg
    of nadir, any yaw) ray-casts the faces at the pixel centres into a z-buffer; visible pixels are
    textured procedurally in each face's metric (u, v) frame (band-limited by the pixel footprint), lit by
    sun (Lambert, orthographic shadow map, glints) and sky, then exposed, tone-mapped, white-balanced,
    blurred, sharpened or not, noised and JPEG-compressed (quality 70-95).

How the labels are defined (pixel coordinates; a pixel is inside when its centre is, as in pycocotools)
    The polygons are the projections of the same 3-D geometry that is drawn: the convex hull of each
    convex part's projected vertices, the parts unioned into one outline, clipped to the frame. Instances
    with fewer than 20 visible pixels are dropped.
    * Nest   -- the whole docking station: body, lid slab, chamfer and base plinth, i.e. lid plus the
      visible sides. Things on its lid (the printed code, a GNSS puck) are inside it; the separate thin
      antenna / weather mast (on a lid corner or beside the box) is not part of it.
    * QRcode -- the projected square of the symbol's modules (the white quiet zone excluded); the code is
      a real qrcode symbol (versions 1-3); not labelled below 4 px side.
    * House  -- the building's silhouette: walls, roof planes with eaves and fascia, parapets, chimneys and
      roof installations (AC units, vents, skylights, solar rows, stair housings); a nest standing on a
      flat roof does not cut a hole into it.
    Trees, cars, fences, hedges, containers, white boxes and painted pads (hard negatives, never
    labelled) are placed so that they never overlap a labelled object in the image; houses never overlap
    each other or the nest. So every label is also the object's visible silhouette, except for the things
    on a nest lid and a nest on a roof.

Simplifications
    Box-like geometry (no curved surfaces besides canopies, no dormers); textures are procedural noise
    and patterns, not photographs; the sky light is uniform (no interreflections); the ground is flat.
"""

import argparse
import json
import math
import os
import sys
import tempfile
import time

try:
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont
    import qrcode
except ImportError as _e:  # pyenv or venv python3 without the Debian packages: retry with Debian's
    _deb = "/usr/bin/python3"
    if (os.path.exists(_deb) and os.path.realpath(sys.executable) != os.path.realpath(_deb)
            and not os.environ.get("FOREIGN_RENDER_REEXEC")):
        os.environ["FOREIGN_RENDER_REEXEC"] = "1"
        os.execv(_deb, [_deb] + sys.argv)
    sys.exit(f"foreign_render.py: needs numpy, PIL and qrcode ({_e}); install python3-numpy python3-pil "
             "python3-qrcode and run it with /usr/bin/python3")

NEAR = 0.05          # near plane (m)
CATS = [{"id": 1, "name": "Nest"}, {"id": 2, "name": "QRcode"}, {"id": 3, "name": "House"}]
CAT_NEST, CAT_QR, CAT_HOUSE = 1, 2, 3
MIN_AREA = 20        # px; smaller visible instances are not labelled
MIN_QR_SIDE = 4.0    # px


# ============================================================================ 2-D geometry
def poly_area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def hull2d(pts):
    """Convex hull (monotone chain), positive orientation (x right, y 'up' in the math sense)."""
    pts = np.unique(np.asarray(pts, np.float64), axis=0)
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-12:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-12:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def convex_gap(P, Q):
    """Largest separating-axis gap between two convex polygons (> 0: disjoint by at least that)."""
    best = -np.inf
    for poly in (P, Q):
        e = np.roll(poly, -1, axis=0) - poly
        ax = np.stack([-e[:, 1], e[:, 0]], 1)
        ln = np.hypot(ax[:, 0], ax[:, 1])
        ok = ln > 1e-12
        ax = ax[ok] / ln[ok, None]
        pa, pb = P @ ax.T, Q @ ax.T
        gap = np.maximum(pb.min(0) - pa.max(0), pa.min(0) - pb.max(0))
        if len(gap):
            best = max(best, float(gap.max()))
    return best


def _signed_dists(p, Q):
    a = Q
    b = np.roll(Q, -1, axis=0)
    e = b - a
    ln = np.hypot(e[:, 0], e[:, 1])
    ln[ln < 1e-15] = 1e-15
    return (e[:, 0] * (p[1] - a[:, 1]) - e[:, 1] * (p[0] - a[:, 0])) / ln


def union_convex(polys, eps=1e-6):
    """Outline(s) of the union of convex, positively oriented polygons. Returns a list of polygons
    whose union (pycocotools semantics) is the union of the inputs."""
    polys = [np.asarray(p, np.float64) for p in polys if len(p) >= 3 and poly_area(np.asarray(p)) > 1e-9]
    if len(polys) <= 1:
        return polys
    segs = []
    for i, P in enumerate(polys):
        n = len(P)
        for k in range(n):
            a, b = P[k], P[(k + 1) % n]
            r = b - a
            ts = [0.0, 1.0]
            for j, Q in enumerate(polys):
                if j == i:
                    continue
                c = Q
                d = np.roll(Q, -1, axis=0)
                s = d - c
                den = r[0] * s[:, 1] - r[1] * s[:, 0]
                ok = np.abs(den) > 1e-14
                q = c - a
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (q[:, 0] * s[:, 1] - q[:, 1] * s[:, 0]) / den
                    uu = (q[:, 0] * r[1] - q[:, 1] * r[0]) / den
                ok &= (uu >= -1e-9) & (uu <= 1 + 1e-9) & (t > 1e-9) & (t < 1 - 1e-9)
                ts.extend(t[ok].tolist())
            ts.sort()
            for t0, t1 in zip(ts[:-1], ts[1:]):
                if t1 - t0 < 1e-10:
                    continue
                mid = a + r * (0.5 * (t0 + t1))
                keep = True
                for j, Q in enumerate(polys):
                    if j == i:
                        continue
                    sd = _signed_dists(mid, Q)
                    m = float(sd.min())
                    if m > eps:
                        keep = False
                        break
                    if m >= -eps:      # on Q's boundary: shared edge
                        kk = int(np.argmin(np.abs(sd)))
                        ed = Q[(kk + 1) % len(Q)] - Q[kk]
                        if float(np.dot(ed, r)) <= 0 or j < i:
                            keep = False
                            break
                if keep:
                    segs.append((a + r * t0, a + r * t1))
    if not segs:
        return polys
    starts = np.array([s[0] for s in segs])
    used = np.zeros(len(segs), bool)
    loops = []
    for s0 in range(len(segs)):
        if used[s0]:
            continue
        loop = [segs[s0][0]]
        used[s0] = True
        cur = s0
        for _ in range(len(segs) + 1):
            end = segs[cur][1]
            if np.hypot(*(end - segs[s0][0])) < 1e-5 and len(loop) > 2:
                break
            d = np.hypot(starts[:, 0] - end[0], starts[:, 1] - end[1])
            d[used] = np.inf
            nxt = int(np.argmin(d))
            if not np.isfinite(d[nxt]) or d[nxt] > 1e-4:
                return polys            # could not chain: fall back to the pieces themselves
            loop.append(segs[nxt][0])
            used[nxt] = True
            cur = nxt
        else:
            return polys
        loops.append(np.array(loop))
    outer = [lp for lp in loops if poly_area(lp) > 1e-9]
    return outer if outer else polys


def clip_rect(poly, W, H):
    """Sutherland-Hodgman clip of a polygon to [0,W] x [0,H]."""
    pts = [tuple(p) for p in poly]
    for axis, val, keep_ge in ((0, 0.0, True), (0, float(W), False), (1, 0.0, True), (1, float(H), False)):
        if not pts:
            return np.zeros((0, 2))
        out = []
        n = len(pts)
        for k in range(n):
            cur, prev = pts[k], pts[k - 1]
            cin = cur[axis] >= val if keep_ge else cur[axis] <= val
            pin = prev[axis] >= val if keep_ge else prev[axis] <= val
            if cin != pin:
                t = (val - prev[axis]) / (cur[axis] - prev[axis])
                ip = [prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])]
                ip[axis] = val
                out.append(tuple(ip))
            if cin:
                out.append(cur)
        pts = out
    return np.array(pts) if len(pts) >= 3 else np.zeros((0, 2))


def raster_polys(polys, W, H):
    """Union of the even-odd fills of polygons at pixel centres (pycocotools annToMask semantics)."""
    out = np.zeros((H, W), bool)
    for P in polys:
        P = np.asarray(P, np.float64)
        if len(P) < 3:
            continue
        x0, y0 = P[:, 0], P[:, 1]
        x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
        ymin, ymax = np.minimum(y0, y1), np.maximum(y0, y1)
        j0 = np.clip(np.ceil(ymin - 0.5), 0, H).astype(np.int64)
        j1 = np.clip(np.ceil(ymax - 0.5), 0, H).astype(np.int64)
        cnt = np.maximum(j1 - j0, 0)
        if cnt.sum() == 0:
            continue
        e = np.repeat(np.arange(len(P)), cnt)
        rows = np.concatenate([np.arange(a, b) for a, b in zip(j0, j1) if b > a])
        yc = rows + 0.5
        xs = x0[e] + (yc - y0[e]) * (x1[e] - x0[e]) / (y1[e] - y0[e])
        order = np.lexsort((xs, rows))
        rows, xs = rows[order], xs[order]
        r, xa, xb = rows[0::2], xs[0::2], xs[1::2]
        a = np.clip(np.ceil(xa - 0.5), 0, W).astype(np.int64)
        b = np.clip(np.ceil(xb - 0.5), 0, W).astype(np.int64)
        diff = np.zeros((H, W + 1), np.int32)
        np.add.at(diff, (r, a), 1)
        np.add.at(diff, (r, b), -1)
        out |= np.cumsum(diff, axis=1)[:, :W] > 0
    return out


# ============================================================================ noise & texture helpers
_NT = np.random.default_rng(918273645).random(512 * 512, dtype=np.float32)
_NTP = np.zeros((513, 513), np.float32)
_NTP[:512, :512] = _NT.reshape(512, 512)
_NTP[512, :512] = _NTP[0, :512]
_NTP[:, 512] = _NTP[:, 0]
_NTP = _NTP.ravel()


def vnoise(x, y):
    """Smooth value noise in [0, 1) on a 512-periodic lattice."""
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = x - xf, y - yf
    xi = xf.astype(np.int32)
    yi = yf.astype(np.int32)
    xi &= 511
    yi &= 511
    i = yi * 513 + xi
    a, b, c, d = _NTP[i], _NTP[i + 1], _NTP[i + 513], _NTP[i + 514]
    sx = fx * fx * (3 - 2 * fx)
    sy = fy * fy * (3 - 2 * fy)
    ab = a + (b - a) * sx
    return ab + (c + (d - c) * sx - ab) * sy


_TEXSIZE, _TEXBASE = 1024, 128
_TEX = {}


def _bake(octaves, seed):
    """A tileable fractal noise texture (first octave 128 texels) with its mip pyramid; each level is stored
    padded by one wrapped row and column so that bilinear lookups need no modulo on the +1 neighbours."""
    rng = np.random.default_rng(seed)
    S = _TEXSIZE
    g = np.arange(S, dtype=np.float32)
    out = np.zeros((S, S), np.float32)
    amp = 1.0
    for k in range(octaves):
        wl = _TEXBASE >> k
        if wl < 2:
            break
        P = S // wl
        lat = rng.random((P, P)).astype(np.float32)
        c = g / wl
        i0 = np.floor(c).astype(np.int64)
        f = c - i0
        f = f * f * (3 - 2 * f)
        i0 %= P
        i1 = (i0 + 1) % P
        a = lat[i0][:, i0]
        b = lat[i0][:, i1]
        cc = lat[i1][:, i0]
        d = lat[i1][:, i1]
        fx, fy = f[None, :], f[:, None]
        ab = a + (b - a) * fx
        out += amp * (ab + (cc + (d - cc) * fx - ab) * fy - 0.5)
        amp *= 0.5
    out = (out - out.mean()) / out.std() * 0.42
    levels = []
    cur = out
    while True:
        s = cur.shape[0]
        pad = np.empty((s + 1, s + 1), np.float32)
        pad[:s, :s] = cur
        pad[s, :s] = cur[0]
        pad[:, s] = pad[:, 0]
        levels.append((pad.ravel(), s))
        if s == 1:
            break
        cur = 0.25 * (cur[0::2, 0::2] + cur[1::2, 0::2] + cur[0::2, 1::2] + cur[1::2, 1::2])
    return levels


def _tex(octaves):
    key = 2 if octaves <= 2 else (4 if octaves <= 4 else 7)
    if key not in _TEX:
        _TEX[key] = _bake(key, 4242 + key)
    return _TEX[key]


def fbm(u, v, lam, fp, octaves=4, seed=0):
    """Fractal noise, zero mean, std ~0.4 (roughly in [-1, 1]): a lookup into a pre-baked, mip-mapped
    tileable texture whose first octave has wavelength lam metres. The mip level follows the pixel
    footprint fp (metres), so detail finer than a pixel is averaged out instead of aliasing."""
    if np.size(u) == 0:
        return np.zeros(np.shape(u), np.float32)
    levels = _tex(octaves)
    texel0 = lam / _TEXBASE
    fpa = np.asarray(fp, np.float32)
    fpm = float(fpa.ravel()[::61].mean()) if fpa.ndim else float(fpa)
    lvl = max(0, int(math.ceil(math.log2(max(fpm / texel0, 1e-9)) - 0.25)))
    if lvl >= len(levels) - 1:
        return np.zeros(np.shape(u), np.float32)
    T, s = levels[lvl]
    sc = 1.0 / (texel0 * (1 << lvl))
    rs = ((seed * 2654435761) % 4294967296) / 4294967296.0
    ang = rs * 6.2831853
    ca, sa = math.cos(ang) * sc, math.sin(ang) * sc
    x = u * ca - v * sa + rs * 7919.0
    y = u * sa + v * ca + rs * 3571.0
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = (x - xf).astype(np.float32, copy=False), (y - yf).astype(np.float32, copy=False)
    xi = xf.astype(np.int32)
    yi = yf.astype(np.int32)
    xi &= s - 1
    yi &= s - 1
    i = yi * (s + 1) + xi
    a, b, c, d = T[i], T[i + 1], T[i + s + 1], T[i + s + 2]
    ab = a + (b - a) * fx
    return ab + (c + (d - c) * fx - ab) * fy


def hash2(i, j, seed):
    """Hash of integer lattice coordinates -> float in [0, 1)."""
    h = (np.asarray(i).astype(np.int64) * 73856093) ^ (np.asarray(j).astype(np.int64) * 19349663) ^ \
        ((seed * 83492791) & 0xFFFFFFFF)
    h &= 0xFFFFFFFF
    h = ((h ^ (h >> 15)) * 2246822519) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 3266489917) & 0xFFFFFFFF
    h ^= h >> 16
    return (h & 0xFFFFFF).astype(np.float32) * np.float32(1.0 / 16777216)


def smooth(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0, 1)
    return t * t * (3 - 2 * t)


def band(d, w, fp):
    """Box-filtered coverage of a stripe |x| < w/2 by a pixel of width fp at distance d."""
    d = np.abs(d)
    h = 0.5 * fp
    lo = np.maximum(d - h, -0.5 * w)
    hi = np.minimum(d + h, 0.5 * w)
    return np.clip((hi - lo) / fp, 0, 1)


def lines(x, period, w, fp, phase=0.0):
    """Anti-aliased periodic stripes of width w centred on multiples of period."""
    f = x / period + phase
    d = np.abs(f - np.round(f)) * period
    fpe = np.minimum(fp, 0.5 * period)
    c = band(d, w, fpe)
    m = np.clip((fp - 0.25 * period) / (0.25 * period), 0, 1)
    return c * (1 - m) + np.minimum(w / period, 1.0) * m


def step_aa(x, fp):
    """Anti-aliased step: 0 for x << 0, 1 for x >> 0 (x in metres)."""
    return np.clip(x / fp + 0.5, 0, 1)


def seg_dist(u, v, a, b):
    ab = (b[0] - a[0], b[1] - a[1])
    l2 = ab[0] ** 2 + ab[1] ** 2 + 1e-12
    t = np.clip(((u - a[0]) * ab[0] + (v - a[1]) * ab[1]) / l2, 0, 1)
    return np.hypot(u - a[0] - t * ab[0], v - a[1] - t * ab[1])


def trim_dist(q):
    """Distance of the face points (q.u, q.v) to the nearest ridge / hip trim segment of the face, or
    None when the face has no trims."""
    f = q.face
    if f is None or not f.trims:
        return None
    d = np.full(len(q.u), np.inf, np.float32)
    for (a, b) in f.trims:
        d = np.minimum(d, seg_dist(q.u, q.v, a, b))
    return d


def lin(c):
    return np.clip(np.asarray(c, np.float32), 0, 1) ** 2.2


def jit(rng, c, s=0.05):
    c = np.asarray(c, np.float64)
    return np.clip(c * (1.0 + rng.normal(0, s)) * (1.0 + rng.normal(0, s * 0.25, 3)), 0, 1)


def pick(rng, lst):
    return lst[int(rng.integers(len(lst)))]


def mixc(a, b, t):
    return a + (b - a) * t[:, None]


class Q:
    """A batch of surface points handed to a material: metric (u, v), pixel footprint fp."""
    __slots__ = ("u", "v", "fp", "face", "sub", "hits")

    def __init__(self, u, v, fp, face=None, sub=None, hits=None):
        self.u, self.v, self.fp, self.face, self.sub, self.hits = u, v, fp, face, sub, hits


# ============================================================================ palettes (sRGB)
GRASS = [(0.33, 0.45, 0.20), (0.29, 0.40, 0.17), (0.38, 0.47, 0.22), (0.40, 0.45, 0.23), (0.31, 0.42, 0.24),
         (0.36, 0.43, 0.19)]
DRYGRASS = [(0.58, 0.54, 0.33), (0.55, 0.50, 0.30), (0.62, 0.57, 0.38)]
SOIL = [(0.42, 0.33, 0.24), (0.50, 0.40, 0.29), (0.36, 0.29, 0.22), (0.55, 0.45, 0.33), (0.47, 0.38, 0.30)]
CROP = [(0.30, 0.45, 0.15), (0.38, 0.50, 0.18), (0.25, 0.38, 0.14), (0.45, 0.52, 0.22)]
SAND = [(0.78, 0.70, 0.55), (0.72, 0.64, 0.50), (0.82, 0.76, 0.62), (0.75, 0.68, 0.58)]
ASPHALT = [(0.22, 0.22, 0.23), (0.28, 0.28, 0.29), (0.33, 0.33, 0.33), (0.19, 0.19, 0.20), (0.26, 0.25, 0.24)]
CONCRETE = [(0.62, 0.61, 0.58), (0.70, 0.69, 0.66), (0.55, 0.55, 0.53), (0.66, 0.63, 0.58)]
GRAVEL = [(0.55, 0.53, 0.50), (0.62, 0.58, 0.52), (0.48, 0.47, 0.46), (0.60, 0.55, 0.47)]
PAVER = [(0.55, 0.38, 0.30), (0.60, 0.58, 0.55), (0.50, 0.47, 0.44), (0.66, 0.57, 0.45), (0.45, 0.44, 0.44),
         (0.62, 0.45, 0.35)]
TILE = [(0.62, 0.30, 0.20), (0.55, 0.25, 0.17), (0.45, 0.28, 0.20), (0.70, 0.40, 0.27), (0.30, 0.29, 0.30),
        (0.22, 0.22, 0.24), (0.28, 0.35, 0.27), (0.50, 0.20, 0.15), (0.40, 0.33, 0.28), (0.60, 0.36, 0.24)]
METAL = [(0.55, 0.56, 0.57), (0.35, 0.36, 0.38), (0.50, 0.18, 0.15), (0.25, 0.38, 0.28), (0.30, 0.35, 0.45),
         (0.20, 0.20, 0.21), (0.68, 0.68, 0.66), (0.45, 0.30, 0.22)]
SLATE = [(0.28, 0.29, 0.32), (0.23, 0.24, 0.27), (0.33, 0.33, 0.35), (0.30, 0.28, 0.27)]
WALLS = [(0.90, 0.88, 0.82), (0.85, 0.80, 0.70), (0.80, 0.76, 0.68), (0.75, 0.74, 0.72), (0.88, 0.82, 0.62),
         (0.80, 0.68, 0.60), (0.93, 0.92, 0.90), (0.70, 0.62, 0.52), (0.78, 0.80, 0.78)]
BRICK = [(0.55, 0.30, 0.22), (0.60, 0.42, 0.32), (0.48, 0.30, 0.25), (0.66, 0.50, 0.38)]
CARS = [(0.92, 0.92, 0.92), (0.70, 0.71, 0.72), (0.08, 0.08, 0.09), (0.40, 0.41, 0.43), (0.55, 0.08, 0.07),
        (0.10, 0.20, 0.45), (0.85, 0.85, 0.83), (0.25, 0.30, 0.25), (0.60, 0.55, 0.45)]
FOLIAGE = [(0.22, 0.35, 0.14), (0.18, 0.30, 0.12), (0.28, 0.40, 0.16), (0.15, 0.25, 0.13), (0.30, 0.38, 0.18),
           (0.24, 0.32, 0.20)]
AUTUMN = [(0.52, 0.45, 0.22), (0.50, 0.36, 0.20), (0.45, 0.45, 0.22)]


# ============================================================================ materials
# A material is called with a Q and returns (albedo (N,3) linear float32, specular weight (scalar or N)).
class Plain:
    def __init__(self, rng, col, var=0.06, lam=0.6, spec=0.0):
        self.c = lin(col)
        self.var, self.lam, self.spec = var, lam, spec
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        b = 1 + self.var * fbm(q.u, q.v, self.lam, q.fp, 3, self.seed)
        return self.c[None, :] * b[:, None], self.spec


class Grass:
    def __init__(self, rng, dry=None):
        self.c = lin(jit(rng, pick(rng, GRASS), 0.06))
        self.cd = lin(jit(rng, pick(rng, DRYGRASS), 0.05))
        self.dry = rng.uniform(0.0, 0.8) if dry is None else dry
        self.mow = rng.random() < 0.35
        self.ma = rng.uniform(0, np.pi)
        self.mw = rng.uniform(0.5, 1.3)
        self.flowers = rng.random() < 0.25
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        n1 = fbm(u, v, 8.0, fp, 3, self.seed)
        t = smooth(0.1, 0.9, (n1 * 0.5 + 0.5) * self.dry * 1.5)
        col = mixc(self.c[None, :].repeat(len(u), 0), self.cd[None, :], t)
        b = 1 + 0.16 * fbm(u, v, 1.6, fp, 3, self.seed + 1) + 0.30 * fbm(u, v, 0.09, fp, 3, self.seed + 2)
        if self.mow:
            s = np.sin((u * math.cos(self.ma) + v * math.sin(self.ma)) * (np.pi / self.mw))
            b = b * (1 + 0.07 * np.clip(s * 3, -1, 1) * np.clip(self.mw / fp / 4 - 0.5, 0, 1))
        col = col * b[:, None]
        if self.flowers:
            f = vnoise(u * 19.0 + 3.3, v * 19.0 + 7.1)
            w = smooth(0.86, 0.93, f) * np.clip(0.06 / fp - 0.3, 0, 1)
            col = mixc(col, lin((0.85, 0.82, 0.55))[None, :], w)
        return col, 0.0


class Field:
    def __init__(self, rng, kind=None):
        self.kind = kind or pick(rng, ["rows", "rows", "stubble", "plough", "meadow"])
        self.ang = rng.uniform(0, np.pi)
        self.sp = rng.uniform(0.45, 0.9)
        self.cw = rng.uniform(0.3, 0.65)
        self.soil = lin(jit(rng, pick(rng, SOIL)))
        self.crop = lin(jit(rng, pick(rng, CROP)))
        self.straw = lin(jit(rng, (0.72, 0.62, 0.40), 0.06))
        self.tram = rng.uniform(12, 24) if rng.random() < 0.6 else 0.0
        self.bw = rng.uniform(2.5, 6.0)
        self.grass = Grass(rng)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        if self.kind == "meadow":
            return self.grass(q)
        ca, sa = math.cos(self.ang), math.sin(self.ang)
        a = u * ca + v * sa
        c = -u * sa + v * ca
        soil = self.soil[None, :] * (1 + 0.12 * fbm(u, v, 2.0, fp, 3, self.seed)
                                     + 0.15 * fbm(u, v, 0.08, fp, 2, self.seed + 5))[:, None]
        if self.kind == "rows":
            grow = self.cw * (1 + 0.35 * fbm(a, c, 4.0, fp, 2, self.seed + 1))
            cov = lines(c, self.sp, np.clip(grow, 0.05, 0.95) * self.sp, fp)
            cov = cov * (0.7 + 0.3 * smooth(-0.4, 0.4, fbm(a * 0.3, c, 0.4, fp, 2, self.seed + 2)))
            crop = self.crop[None, :] * (1 + 0.2 * fbm(u, v, 0.25, fp, 3, self.seed + 3))[:, None]
            col = mixc(soil, crop, cov)
        elif self.kind == "stubble":
            bi = np.floor(c / self.bw)
            b = 1 + 0.08 * (hash2(bi, bi * 0 + 3, self.seed) - 0.5) * 2
            b = b * (1 - 0.12 * lines(c, 0.2, 0.07, fp)) * (1 + 0.10 * fbm(a, c, 1.5, fp, 3, self.seed + 2))
            col = self.straw[None, :] * b[:, None]
            col = mixc(col, soil, 0.35 * smooth(0.2, 0.7, fbm(u, v, 6.0, fp, 2, self.seed + 4)))
        else:  # plough
            fz = np.sin(c * (2 * np.pi / 0.35))
            fz = fz * np.clip(0.35 / fp / 3 - 0.5, 0, 1)
            col = soil * (1 + 0.22 * fz + 0.1 * fbm(u, v, 0.15, fp, 2, self.seed + 6))[:, None]
        if self.tram > 0:
            d = c - np.round(c / self.tram) * self.tram
            t = band(np.abs(d) - 0.9, 0.45, fp)
            col = mixc(col, soil * 0.95, t * 0.85)
        return col, 0.0


class Dirt:
    def __init__(self, rng):
        self.c = lin(jit(rng, pick(rng, SOIL)))
        self.c2 = lin(jit(rng, pick(rng, SOIL)))
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        t = smooth(-0.3, 0.5, fbm(u, v, 5.0, fp, 3, self.seed))
        col = mixc(self.c[None, :].repeat(len(u), 0), self.c2[None, :], t)
        b = 1 + 0.12 * fbm(u, v, 0.8, fp, 3, self.seed + 1)
        peb = vnoise(u * 30.0 + 5.5, v * 30.0 + 1.7)
        pw = np.clip(0.03 / fp - 0.3, 0, 1)
        b = b * (1 + pw * (0.35 * smooth(0.78, 0.85, peb) - 0.2 * smooth(0.2, 0.12, peb)))
        return col * b[:, None], 0.0


class Sand:
    def __init__(self, rng):
        self.c = lin(jit(rng, pick(rng, SAND), 0.04))
        self.ang = rng.uniform(0, np.pi)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        c = -u * math.sin(self.ang) + v * math.cos(self.ang)
        w = fbm(u, v, 2.0, fp, 2, self.seed)
        rip = np.sin((c / 0.11 + 2.5 * w) * 2 * np.pi) * np.clip(0.11 / fp / 3 - 0.5, 0, 1)
        b = 1 + 0.06 * rip + 0.08 * fbm(u, v, 4.0, fp, 3, self.seed + 1) + 0.08 * fbm(u, v, 0.05, fp, 2, self.seed + 2)
        return self.c[None, :] * b[:, None], 0.0


class Gravel:
    def __init__(self, rng, col=None, size=None):
        self.c = lin(jit(rng, col if col is not None else pick(rng, GRAVEL), 0.05))
        self.s = size or rng.uniform(0.015, 0.04)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        b = 1 + 0.10 * fbm(u, v, 3.0, fp, 3, self.seed)
        st = vnoise(u / self.s + 11.0, v / self.s + 3.0)
        st2 = vnoise(u / (self.s * 0.7) + 1.0, v / (self.s * 0.7) + 13.0)
        w = np.clip(self.s / fp - 0.4, 0, 1)
        b = b * (1 + w * (0.45 * (smooth(0.25, 0.75, st) - 0.5) + 0.25 * (st2 - 0.5)))
        return self.c[None, :] * b[:, None], 0.0


class Asphalt:
    def __init__(self, rng, col=None):
        self.c = lin(jit(rng, col if col is not None else pick(rng, ASPHALT), 0.04))
        self.patch = rng.uniform(0, 0.3)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        b = 1 + 0.07 * fbm(u, v, 6.0, fp, 3, self.seed) + 0.12 * fbm(u, v, 0.05, fp, 3, self.seed + 1)
        w = np.clip(0.012 / fp - 0.4, 0, 1)
        if w.any():
            st = vnoise(u * 110.0 + 7.7, v * 110.0 + 1.3)
            b = b * (1 + w * (0.5 * smooth(0.8, 0.9, st) - 0.25 * smooth(0.25, 0.15, st)))
        ci, cj = np.floor(u / 3.7), np.floor(v / 2.9)
        h = hash2(ci, cj, self.seed)
        patch = (h < self.patch * 0.5).astype(np.float32)
        b = b * (1 - 0.12 * patch)
        oil = smooth(0.55, 0.8, fbm(u, v, 1.5, fp, 3, self.seed + 2))
        b = b * (1 - 0.25 * oil * self.patch)
        return self.c[None, :] * b[:, None], 0.02


class Concrete:
    def __init__(self, rng, col=None, slab=None, joint=True):
        self.c = lin(jit(rng, col if col is not None else pick(rng, CONCRETE), 0.04))
        self.sx = slab or rng.uniform(2.0, 5.0)
        self.sy = slab or rng.uniform(2.0, 5.0)
        self.joint = joint
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        b = 1 + 0.06 * fbm(u, v, 4.0, fp, 3, self.seed) + 0.08 * fbm(u, v, 0.06, fp, 2, self.seed + 1)
        if self.joint:
            i, j = np.floor(u / self.sx), np.floor(v / self.sy)
            b = b * (1 + 0.06 * (hash2(i, j, self.seed) - 0.5))
            jn = np.maximum(lines(u, self.sx, 0.012, fp), lines(v, self.sy, 0.012, fp))
            b = b * (1 - 0.45 * jn)
        st = smooth(0.45, 0.9, fbm(u, v, 2.5, fp, 3, self.seed + 2))
        b = b * (1 - 0.15 * st)
        return self.c[None, :] * b[:, None], 0.03


class Pavers:
    def __init__(self, rng, kind=None):
        self.kind = kind or pick(rng, ["running", "stack", "slab", "running"])
        if self.kind == "running":
            self.lx, self.ly = rng.uniform(0.18, 0.26), rng.uniform(0.09, 0.13)
        elif self.kind == "stack":
            self.lx = self.ly = rng.uniform(0.2, 0.4)
        else:
            self.lx, self.ly = rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8)
        c0 = pick(rng, PAVER)
        self.cols = [lin(jit(rng, c0, 0.03))]
        if rng.random() < 0.3:   # a second, similar tone mixed in
            self.cols.append(lin(jit(rng, c0, 0.08)))
        self.joint = lin(jit(rng, pick(rng, [(0.35, 0.34, 0.32), (0.7, 0.66, 0.58)]), 0.03))
        self.jw = rng.uniform(0.004, 0.009)
        self.ang = pick(rng, [0.0, np.pi / 2]) + rng.normal(0, 0.0)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        if self.ang:
            u, v = v, -u
        row = np.floor(v / self.ly)
        off = 0.5 * (np.mod(row, 2)) if self.kind == "running" else 0.0
        cu = u / self.lx + off
        col_i = np.floor(cu)
        h = hash2(col_i, row, self.seed)
        base = np.zeros((len(u), 3), np.float32)
        k = np.minimum((h * len(self.cols)).astype(np.int64), len(self.cols) - 1)
        for i, c in enumerate(self.cols):
            base[k == i] = c
        w = np.clip(min(self.lx, self.ly) / fp / 2.5 - 0.5, 0, 1)
        b = 1 + w * 0.16 * (hash2(col_i, row, self.seed + 7) - 0.5) + 0.08 * fbm(u, v, 2.0, fp, 3, self.seed + 1)
        base = base * b[:, None]
        avg = sum(self.cols) / len(self.cols)
        base = base * w[:, None] + avg[None, :] * (1 - w[:, None]) * b[:, None]
        jn = np.maximum(lines(cu * self.lx, self.lx, self.jw, fp), lines(v, self.ly, self.jw, fp))
        base = mixc(base, self.joint[None, :], jn)
        return base, 0.02


class Road:
    """Asphalt carriageway with markings, kerbs and sidewalks; v is the across-road coordinate."""

    def __init__(self, rng, hw, kerb, side, rural=False):
        self.hw, self.kw, self.sw = hw, kerb, side
        self.rural = rural
        self.asph = Asphalt(rng) if not rural else Gravel(rng, pick(rng, GRAVEL + SOIL), 0.03)
        self.kerb = Concrete(rng, (0.72, 0.71, 0.68), 1.0)
        self.walk = Pavers(rng) if rng.random() < 0.6 else Concrete(rng, None, rng.uniform(1.2, 2.0))
        self.paint = lin(pick(rng, [(0.88, 0.88, 0.86), (0.88, 0.88, 0.86), (0.85, 0.70, 0.22)]))
        self.dash = rng.uniform(2.5, 4.5)
        self.gap = rng.uniform(3.0, 7.0)
        self.center = rng.random() < 0.75
        self.edge = rng.random() < 0.6
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        av = np.abs(v)
        col, _ = self.asph(q)
        if self.rural:
            g = 1 - 0.15 * band(av - self.hw * 0.45, self.hw * 0.3, fp)
            return col * g[:, None], 0.0
        P = self.dash + self.gap
        f = np.mod(u, P)
        dash = band(f - self.dash / 2, self.dash, fp)
        wear = 0.75 + 0.25 * smooth(-0.5, 0.3, fbm(u, v, 0.7, fp, 2, self.seed))
        paint = np.zeros(len(u), np.float32)
        if self.center:
            paint = np.maximum(paint, band(v, 0.13, fp) * dash)
        if self.edge:
            paint = np.maximum(paint, band(av - (self.hw - 0.35), 0.13, fp))
        col = mixc(col, self.paint[None, :], paint * wear)
        if self.kw > 0:
            k = step_aa(av - self.hw, fp)
            if k.any():
                kc, _ = self.kerb(q)
                col = mixc(col, kc, k)
        if self.sw > 0:
            s = step_aa(av - self.hw - self.kw, fp)
            if s.any():
                sc, _ = self.walk(q)
                col = mixc(col, sc, s)
        return col, 0.02


class Markings:
    """A painted pad (landing H / circle / box) on concrete or asphalt: a hard negative."""

    def __init__(self, rng, r):
        self.base = Concrete(rng, None, r) if rng.random() < 0.6 else Asphalt(rng)
        self.r = r
        self.kind = pick(rng, ["H", "circle", "box", "cross"])
        self.paint = lin(pick(rng, [(0.9, 0.9, 0.88), (0.88, 0.72, 0.2), (0.85, 0.85, 0.8)]))
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        col, sp = self.base(q)
        r = self.r * 0.8
        w = 0.1 * r
        p = np.zeros(len(u), np.float32)
        rr = np.hypot(u, v)
        if self.kind in ("H", "circle"):
            p = np.maximum(p, band(rr - r, w, fp))
        if self.kind == "H":
            bars = np.minimum(band(np.abs(u) - 0.3 * r, 0.08 * r, fp), band(v, 0.6 * r, fp))
            cross = np.minimum(band(u, 0.6 * r, fp), band(v, 0.08 * r, fp))
            p = np.maximum(p, np.maximum(bars, cross))
        if self.kind == "box":
            p = np.maximum(p, np.minimum(band(np.maximum(np.abs(u), np.abs(v)) - r, w, fp), 1))
        if self.kind == "cross":
            p = np.maximum(p, np.maximum(np.minimum(band(u, w, fp), band(v, 1.4 * r, fp)),
                                         np.minimum(band(v, w, fp), band(u, 1.4 * r, fp))))
        wear = 0.8 + 0.2 * smooth(-0.4, 0.4, fbm(u, v, 0.5, fp, 2, self.seed))
        return mixc(col, self.paint[None, :], p * wear), sp


class Tarp:
    def __init__(self, rng):
        self.c = lin(pick(rng, [(0.88, 0.88, 0.86), (0.85, 0.87, 0.9), (0.3, 0.45, 0.7), (0.8, 0.8, 0.78)]))
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        b = 1 + 0.12 * fbm(u, v, 0.8, fp, 4, self.seed)
        cr = np.abs(fbm(u, v, 1.2, fp, 2, self.seed + 1))
        b = b * (1 - 0.25 * smooth(0.08, 0.0, cr))
        return self.c[None, :] * b[:, None], 0.05


class Decaled:
    """A base material with rectangular decals (solar panels, skylights) in (u, v)."""

    def __init__(self, base, decals):
        self.base, self.decals = base, decals

    def __call__(self, q):
        col, sp = self.base(q)
        sp = np.broadcast_to(np.asarray(sp, np.float32), (len(q.u),)).copy()
        for (u0, v0, u1, v1, mat) in self.decals:
            m = (q.u >= u0) & (q.u <= u1) & (q.v >= v0) & (q.v <= v1)
            if m.any():
                qq = Q(q.u[m] - u0, q.v[m] - v0, q.fp[m], q.face)
                c2, s2 = mat(qq)
                col[m] = c2
                sp[m] = s2
        return col, sp


class Solar:
    def __init__(self, rng):
        self.c = lin(pick(rng, [(0.07, 0.09, 0.18), (0.05, 0.06, 0.08), (0.10, 0.13, 0.25)]))
        self.frame = lin((0.7, 0.72, 0.74))
        self.cell = rng.uniform(0.15, 0.17)
        self.pw, self.ph = rng.uniform(0.98, 1.05), rng.uniform(1.6, 1.75)

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        col = self.c[None, :] * (1 + 0.05 * np.sin(u * 3.1 + v * 1.7))[:, None]
        cl = np.maximum(lines(u, self.cell, 0.004, fp), lines(v, self.cell, 0.004, fp))
        col = mixc(col, self.frame[None, :] * 0.5, cl * 0.5)
        fr = np.maximum(lines(u, self.pw, 0.035, fp), lines(v, self.ph, 0.035, fp))
        col = mixc(col, self.frame[None, :], fr)
        return col, 0.5


class Glass:
    def __init__(self, rng, tint=None):
        self.c = lin(tint if tint is not None else pick(rng, [(0.12, 0.15, 0.18), (0.2, 0.25, 0.3),
                                                               (0.1, 0.12, 0.12)]))
        self.frame = lin(pick(rng, [(0.8, 0.8, 0.8), (0.3, 0.3, 0.3), (0.6, 0.6, 0.62)]))
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        col = self.c[None, :] * (1 + 0.25 * fbm(u, v, 1.5, fp, 2, self.seed))[:, None]
        fr = np.maximum(lines(u, 0.6, 0.04, fp), lines(v, 0.6, 0.04, fp))
        return mixc(col, self.frame[None, :], fr * 0.8), 0.7


class RoofTiles:
    def __init__(self, rng, kind=None, col=None):
        self.kind = kind or pick(rng, ["pan", "flat", "slate", "shingle", "pan"])
        if col is None:
            col = pick(rng, SLATE if self.kind == "slate" else TILE)
        self.c = lin(jit(rng, col, 0.05))
        ch, tw = {"pan": ((0.30, 0.38), (0.20, 0.30)), "flat": ((0.28, 0.36), (0.25, 0.33)),
                  "slate": ((0.18, 0.25), (0.22, 0.32)), "shingle": ((0.13, 0.16), (0.30, 0.36))}[self.kind]
        self.ch, self.tw = rng.uniform(*ch), rng.uniform(*tw)
        self.jit = {"pan": 0.08, "flat": 0.08, "slate": 0.14, "shingle": 0.12}[self.kind] * rng.uniform(0.5, 1.5)
        self.dirt = rng.uniform(0, 0.35)
        self.moss = rng.uniform(0, 0.5) if rng.random() < 0.4 else 0.0
        self.cap = lin(jit(rng, col, 0.05)) * rng.uniform(0.75, 1.05)
        self.capw = rng.uniform(0.12, 0.2)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        row = np.floor(v / self.ch)
        fv = v / self.ch - row
        off = 0.5 * np.mod(row, 2)
        cu = u / self.tw + off
        ci = np.floor(cu)
        fu = cu - ci
        w = np.clip(self.ch / fp / 2.5 - 0.6, 0, 1)
        wt = np.clip(self.tw / fp / 2.5 - 0.6, 0, 1)
        b = 0.84 + 0.30 * fv
        b = b * (1 - 0.35 * band(fv * self.ch, 0.025, fp))
        if self.kind == "pan":
            b = b * (1 + 0.22 * np.sin(2 * np.pi * fu) * wt)
        else:
            b = b * (1 - 0.3 * band((fu - np.round(fu)) * self.tw, 0.008, fp) * wt)
        b = 1 + (b - 1) * w
        tj = (hash2(ci, row, self.seed) - 0.5) * 2 * self.jit * np.minimum(w, wt)
        col = self.c[None, :] * ((b + tj) * (1 - self.dirt * np.clip(fbm(u, v, 3.0, fp, 3, self.seed + 1), 0, 1)))[:, None]
        if self.moss > 0:
            m = smooth(0.3, 0.8, fbm(u, v, 1.2, fp, 3, self.seed + 2)) * self.moss
            col = mixc(col, lin((0.35, 0.38, 0.2))[None, :], m)
        d = trim_dist(q)
        if d is not None:
            cap = band(d, 2 * self.capw, fp)
            if cap.any():
                cc = self.cap[None, :] * (1 - 0.15 * lines(u + v, 0.33, 0.02, fp))[:, None]
                col = mixc(col, cc, cap)
        return col, 0.03


class RoofMetal:
    def __init__(self, rng, col=None):
        self.c = lin(jit(rng, col if col is not None else pick(rng, METAL), 0.04))
        self.corr = rng.random() < 0.45
        self.sp = rng.uniform(0.08, 0.2) if self.corr else rng.uniform(0.4, 0.6)
        self.rust = rng.uniform(0, 0.5) if rng.random() < 0.25 else 0.0
        self.spec = rng.uniform(0.15, 0.45)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        if self.corr:
            b = 1 + 0.08 * np.sin(u * (2 * np.pi / self.sp)) * np.clip(self.sp / fp / 4 - 0.5, 0, 1)
        else:
            f = u / self.sp
            d = (f - np.round(f)) * self.sp
            b = 1 + 0.35 * band(d - 0.012, 0.014, fp) - 0.3 * band(d + 0.012, 0.014, fp)
        b = b * (1 + 0.05 * fbm(u, v * 0.15, 2.0, fp, 3, self.seed))
        col = self.c[None, :] * b[:, None]
        if self.rust > 0:
            r = smooth(0.3, 0.8, fbm(u, v, 2.0, fp, 4, self.seed + 1)) * self.rust
            col = mixc(col, lin((0.45, 0.25, 0.13))[None, :], r)
        d = trim_dist(q)
        if d is not None:
            col = col * (1 + 0.12 * band(d, 0.3, fp))[:, None]
        return col, self.spec


class FlatRoof:
    def __init__(self, rng, kind=None):
        self.kind = kind or pick(rng, ["gravel", "membrane", "membrane", "bitumen", "pavers", "green", "concrete"])
        self.seed = int(rng.integers(1 << 30))
        if self.kind == "gravel":
            self.sub = Gravel(rng, pick(rng, GRAVEL + [(0.5, 0.5, 0.5)]), rng.uniform(0.01, 0.03))
        elif self.kind == "pavers":
            self.sub = Pavers(rng, "slab")
        elif self.kind == "concrete":
            self.sub = Concrete(rng, None, rng.uniform(3, 6))
        else:
            self.sub = None
        self.c = lin(jit(rng, {"membrane": pick(rng, [(0.78, 0.79, 0.78), (0.55, 0.56, 0.57), (0.16, 0.16, 0.17),
                                                       (0.62, 0.62, 0.6)]),
                               "bitumen": pick(rng, [(0.25, 0.24, 0.23), (0.32, 0.30, 0.28)]),
                               "green": (0.35, 0.42, 0.22)}.get(self.kind, (0.5, 0.5, 0.5)), 0.04))
        self.sw = rng.uniform(0.9, 2.0)
        self.sdir = int(rng.integers(2))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        if self.sub is not None:
            col, sp = self.sub(q)
        else:
            s = u if self.sdir == 0 else v
            b = 1 + 0.06 * fbm(u, v, 3.0, fp, 3, self.seed) + 0.06 * fbm(u, v, 0.05, fp, 2, self.seed + 1)
            if self.kind == "membrane":
                b = b * (1 - 0.12 * lines(s, self.sw, 0.05, fp)) * (1 + 0.06 * lines(s + 0.04, self.sw, 0.03, fp))
                b = b * (1 - 0.2 * smooth(0.45, 0.8, fbm(u, v, 2.0, fp, 3, self.seed + 2)))
            elif self.kind == "bitumen":
                b = b * (1 - 0.15 * lines(s, 1.0, 0.03, fp))
            col = self.c[None, :] * b[:, None]
            if self.kind == "green":
                t = fbm(u, v, 1.5, fp, 4, self.seed + 3)
                col = mixc(col, lin((0.45, 0.33, 0.24))[None, :], 0.35 * smooth(0.0, 0.8, t))
                col = mixc(col, lin((0.52, 0.5, 0.3))[None, :], 0.3 * smooth(0.1, 0.8, -t))
                col = col * (1 + 0.25 * fbm(u, v, 0.08, fp, 2, self.seed + 4))[:, None]
            sp = 0.04
        f = q.face
        if f is not None and f.data.get("ao_rect"):
            e = np.minimum(np.minimum(u - f.umin, f.umax - u), np.minimum(v - f.vmin, f.vmax - v))
            col = col * (1 - 0.3 * np.exp(-np.maximum(e, 0) / 0.25))[:, None]
        return col, sp


class Wall:
    def __init__(self, rng, top, kind=None, storey=None):
        self.kind = kind or pick(rng, ["plaster", "plaster", "brick", "cladding"])
        self.top = top
        base = pick(rng, BRICK if self.kind == "brick" else WALLS)
        self.c = lin(jit(rng, base, 0.05))
        self.sh = storey or rng.uniform(2.7, 3.2)
        self.sill, self.wh = rng.uniform(0.8, 1.0), rng.uniform(1.1, 1.5)
        self.ww, self.sp = rng.uniform(0.8, 1.6), rng.uniform(2.2, 3.6)
        self.ribbon = rng.random() < 0.2
        self.glass = lin(pick(rng, [(0.10, 0.12, 0.15), (0.16, 0.2, 0.24), (0.08, 0.08, 0.09)]))
        self.frame = lin(pick(rng, [(0.92, 0.92, 0.9), (0.35, 0.25, 0.18), (0.3, 0.3, 0.32)]))
        self.windows = rng.random() < 0.9
        self.rib = rng.uniform(0.2, 0.9)
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        b = 1 + 0.05 * fbm(u, v, 2.0, fp, 3, self.seed)
        if self.kind == "brick":
            row = np.floor(v / 0.075)
            cu = u / 0.25 + 0.5 * np.mod(row, 2)
            w = np.clip(0.075 / fp / 2 - 0.5, 0, 1)
            b = b * (1 + w * (0.12 * (hash2(np.floor(cu), row, self.seed) - 0.5) - 0.15 * lines(v, 0.075, 0.01, fp)))
        elif self.kind == "cladding":
            b = b * (1 - 0.12 * lines(u, self.rib, 0.03, fp))
        b = b * (1 - 0.35 * np.exp(-np.maximum(v, 0) / 0.35))
        col = self.c[None, :] * b[:, None]
        sp = np.zeros(len(u), np.float32)
        f = q.face
        if self.windows and f is not None:
            L = f.umax - f.umin
            k = np.floor(v / self.sh)
            fv = v - k * self.sh
            inrow = (fv > self.sill) & (fv < self.sill + self.wh) & (k * self.sh + self.sill + self.wh < self.top - 0.25)
            if self.ribbon:
                inwin = inrow & (u > f.umin + 0.6) & (u < f.umax - 0.6)
                fr = inwin & ((np.abs(fv - self.sill) < 0.06) | (np.abs(fv - self.sill - self.wh) < 0.06)
                              | (np.abs(np.mod(u, 1.5)) < 0.06))
            else:
                n = max(int((L - 0.8) // self.sp), 0)
                if n >= 1:
                    first = f.umin + (L - (n - 1) * self.sp) / 2
                    idx = np.clip(np.round((u - first) / self.sp), 0, n - 1)
                    du = np.abs(u - first - idx * self.sp)
                    inwin = inrow & (du < self.ww / 2)
                    fr = inwin & ((du > self.ww / 2 - 0.06) | (np.abs(fv - self.sill) < 0.06)
                                  | (np.abs(fv - self.sill - self.wh) < 0.06))
                else:
                    inwin = np.zeros(len(u), bool)
                    fr = inwin
            col[inwin] = self.glass
            col[fr] = self.frame
            sp[inwin & ~fr] = 0.6
        return col, sp


class Foliage:
    def __init__(self, rng, col=None):
        if col is None:
            col = pick(rng, AUTUMN) if rng.random() < 0.08 else pick(rng, FOLIAGE)
        self.c = lin(jit(rng, col, 0.08))
        self.c2 = lin(jit(rng, col, 0.1)) * rng.uniform(0.6, 1.1)
        self.seed = int(rng.integers(1 << 30))

    def sphere(self, P, nrm, fp):
        x = P[:, 0].astype(np.float32)
        y = P[:, 1].astype(np.float32)
        z = P[:, 2].astype(np.float32)
        n1 = fbm(x + 0.6 * z, y - 0.4 * z, 0.9, fp, 3, self.seed)
        n2 = fbm(x - 0.5 * z, y + 0.7 * z, 0.18, fp, 2, self.seed + 1)
        n3 = fbm(x + 0.8 * z, y - 0.3 * z, 0.05, fp, 2, self.seed + 4)
        col = mixc(self.c[None, :].repeat(len(x), 0), self.c2[None, :], smooth(-0.5, 0.5, n1))
        col = col * (1 + 0.3 * n2 + 0.35 * n3)[:, None] * (1 - 0.45 * smooth(-0.35, -0.7, n1))[:, None]
        col = col * (1 - 0.4 * smooth(-0.3, -0.6, n3))[:, None]
        gx = fbm(x, y + 0.3 * z, 0.6, fp, 2, self.seed + 2)
        gy = fbm(x + 0.3 * z, y, 0.6, fp, 2, self.seed + 3)
        nn = nrm + 0.7 * np.stack([gx, gy, np.zeros_like(gx)], 1)
        nn /= np.linalg.norm(nn, axis=1, keepdims=True)
        return col, 0.0, nn

    def __call__(self, q):
        n1 = fbm(q.u, q.v, 0.5, q.fp, 3, self.seed)
        col = self.c[None, :] * (1 + 0.35 * n1 + 0.2 * fbm(q.u, q.v, 0.12, q.fp, 2, self.seed + 1))[:, None]
        return col, 0.0


class ACTop:
    def __init__(self, rng, hx, hy):
        self.c = lin(jit(rng, pick(rng, [(0.8, 0.8, 0.78), (0.7, 0.71, 0.72), (0.85, 0.84, 0.8)]), 0.03))
        nf = 2 if hx > 1.4 * hy else 1
        r = min(hy * 0.8, hx / nf * 0.8)
        self.fans = [((i + 0.5) * 2 * hx / nf - hx, 0.0, r) for i in range(nf)]

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        col = self.c[None, :].repeat(len(u), 0)
        for (fx, fy, r) in self.fans:
            d = np.hypot(u - fx, v - fy)
            disc = step_aa(r - d, fp)
            g = 1 - 0.5 * lines(d, 0.05, 0.01, fp)
            hub = step_aa(0.18 * r - d, fp)
            fan = (lin((0.12, 0.12, 0.13))[None, :] * g[:, None]) * (1 - hub[:, None]) + self.c[None, :] * 0.6 * hub[:, None]
            col = mixc(col, fan, disc)
        return col, 0.1


class NestLid:
    """The nest lid: plastic/powder-coat, rim, seams, dirt, decoration and the printed QR sticker."""

    def __init__(self, rng, col, ax, ay, qr=None):
        self.c = lin(col)
        self.ax, self.ay = ax, ay
        self.rim = rng.uniform(0.015, 0.06) if rng.random() < 0.35 else 0.0
        self.rimc = lin(jit(rng, (0.62, 0.63, 0.64), 0.05))
        self.seams = []
        r = rng.random()
        if r < 0.35:
            self.seams.append((0, rng.normal(0, 0.02) * ax))
        elif r < 0.5:
            self.seams.append((1, rng.normal(0, 0.02) * ay))
        elif r < 0.62:
            s = rng.uniform(0.55, 0.8)
            self.seams += [(0, s * ax), (0, -s * ax)]
        self.sw = rng.uniform(0.004, 0.012)
        self.dirt = rng.uniform(0, 0.3)
        self.qr = qr
        self.deco = None
        if qr is None:
            r = rng.random()
            if r < 0.3:
                self.deco = ("stripe", int(rng.integers(2)), rng.uniform(-0.5, 0.5), rng.uniform(0.03, 0.1),
                             lin(pick(rng, [(0.15, 0.3, 0.65), (0.85, 0.4, 0.1), (0.7, 0.1, 0.1), (0.2, 0.5, 0.25),
                                            (0.2, 0.2, 0.22)])))
            elif r < 0.55:
                self.deco = ("logo", rng.uniform(-0.4, 0.4) * ax, rng.uniform(-0.4, 0.4) * ay,
                             rng.uniform(0.15, 0.35) * ax, rng.uniform(0.05, 0.12) * ay,
                             lin(pick(rng, [(0.15, 0.15, 0.18), (0.15, 0.3, 0.65), (0.7, 0.15, 0.1)])))
        self.puck = None
        self.seed = int(rng.integers(1 << 30))

    def qr_local(self, u, v):
        qd = self.qr
        c, s = math.cos(qd["phi"]), math.sin(qd["phi"])
        du, dv = u - qd["cx"], v - qd["cy"]
        return du * c + dv * s, -du * s + dv * c

    def qr_value(self, su, sv):
        """1 = white sticker, 0 = dark module, -1 = outside the sticker."""
        qd = self.qr
        hq, hs = qd["q"] / 2, qd["qs"] / 2
        out = np.full(su.shape, -1.0, np.float32)
        st = (np.abs(su) <= hs) & (np.abs(sv) <= hs)
        out[st] = 1.0
        md = st & (np.abs(su) < hq) & (np.abs(sv) < hq)
        N = qd["M"].shape[0]
        m = qd["q"] / N
        col = np.clip(np.floor((su[md] + hq) / m).astype(np.int64), 0, N - 1)
        row = np.clip(np.floor((hq - sv[md]) / m).astype(np.int64), 0, N - 1)
        out[md] = np.where(qd["M"][row, col], 0.0, 1.0)
        return out

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        ax, ay = self.ax, self.ay
        b = 1 + 0.025 * fbm(u, v, 0.4, fp, 3, self.seed)
        edge = np.minimum(ax - np.abs(u), ay - np.abs(v))
        d = self.dirt * (0.6 * np.clip(fbm(u, v, 0.6, fp, 3, self.seed + 1) + 0.2, 0, 1) + 0.5 * np.exp(-np.maximum(edge, 0) / 0.06))
        col = self.c[None, :] * (b * (1 - 0.35 * d))[:, None]
        col = mixc(col, lin((0.45, 0.40, 0.33))[None, :], 0.25 * d)
        if self.rim > 0:
            col = mixc(col, self.rimc[None, :], step_aa(self.rim - edge, fp))
        for (axis, pos) in self.seams:
            s = band((u if axis == 0 else v) - pos, self.sw, fp)
            col = col * (1 - 0.6 * s)[:, None]
        if self.deco is not None:
            if self.deco[0] == "stripe":
                _, axis, pos, w, c = self.deco
                s = band((u / ax if axis == 0 else v / ay) - pos, w, fp / (ax if axis == 0 else ay))
                col = mixc(col, c[None, :], s)
            else:
                _, cx, cy, w, h, c = self.deco
                inb = step_aa(w / 2 - np.abs(u - cx), fp) * step_aa(h / 2 - np.abs(v - cy), fp)
                txt = lines(v - cy, h / 3, h / 6, fp) * (hash2(np.floor((u - cx) / (h / 2.5)), np.floor((v - cy) / (h / 3)) * 0, self.seed) > 0.2)
                col = mixc(col, c[None, :], inb * np.maximum(0.25, txt))
        if self.qr is not None:
            qd = self.qr
            su, sv = self.qr_local(u, v)
            hs = qd["qs"] / 2
            near = (np.abs(su) < hs + 1.5 * fp) & (np.abs(sv) < hs + 1.5 * fp)
            if near.any():
                idx = np.nonzero(near)[0]
                mod_px = qd["q"] / qd["M"].shape[0] / fp[idx]
                white = lin(qd["white"])
                dark = lin(qd["dark"])
                val = self.qr_value(su[idx], sv[idx])
                ss = mod_px < 4.0
                if ss.any() and q.sub is not None:
                    ii = idx[ss]
                    acc = np.zeros((len(ii), 3), np.float32)
                    offs = [(-0.375 + 0.25 * a, -0.375 + 0.25 * b) for a in range(4) for b in range(4)]
                    for (ox, oy) in offs:
                        uu, vv = q.sub(ox, oy, ii)
                        s2u, s2v = self.qr_local(uu, vv)
                        vv2 = self.qr_value(s2u, s2v)
                        c = np.where((vv2 < 0)[:, None], col[ii], np.where((vv2 > 0.5)[:, None], white, dark))
                        acc += c
                    col[ii] = acc / len(offs)
                rest = idx[~ss] if q.sub is not None else idx
                vr = val[~ss] if q.sub is not None else val
                ins = vr >= 0
                col[rest[ins]] = np.where((vr[ins] > 0.5)[:, None], white[None, :], dark[None, :])
                hq = qd["q"] / 2
                hit = (np.abs(su) < hq) & (np.abs(sv) < hq)
                if q.hits is not None and hit.any():
                    q.hits.append((qd["owner"], hit))
        return col, 0.05


class NestSide:
    def __init__(self, rng, col):
        self.c = lin(col) * rng.uniform(0.9, 1.0)
        self.panel = rng.uniform(0.35, 0.8)
        self.louver = rng.random() < 0.6
        self.lsides = set(rng.choice(4, size=int(rng.integers(1, 3)), replace=False).tolist())
        self.stripe = lin(pick(rng, [(0.15, 0.3, 0.65), (0.85, 0.4, 0.1), (0.3, 0.3, 0.32)])) if rng.random() < 0.3 else None
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        f = q.face
        b = 1 + 0.03 * fbm(u, v, 0.4, fp, 3, self.seed)
        b = b * (1 - 0.4 * lines(u - f.umin, self.panel, 0.006, fp))
        b = b * (1 - 0.35 * np.exp(-np.maximum(v - f.vmin, 0) / 0.08))
        col = self.c[None, :] * b[:, None]
        if self.louver and f.data.get("side") in self.lsides:
            L, Hh = f.umax - f.umin, f.vmax - f.vmin
            inb = (np.abs(u - (f.umin + L / 2)) < L * 0.2) & (np.abs(v - (f.vmin + Hh * 0.5)) < Hh * 0.2)
            col[inb] *= (1 - 0.6 * lines(v[inb], 0.025, 0.008, fp[inb]))[:, None]
        if self.stripe is not None:
            Hh = f.vmax - f.vmin
            s = band(v - (f.vmin + 0.7 * Hh), 0.08 * Hh + 0.02, fp)
            col = mixc(col, self.stripe[None, :], s)
        return col, 0.05


class CarPaint:
    def __init__(self, rng, col):
        self.c = lin(jit(rng, col, 0.03))

    def __call__(self, q):
        b = 1 + 0.04 * np.sin(q.u * 1.3 + q.v * 0.7)
        return self.c[None, :] * b[:, None], 0.45


class Corrugated:
    def __init__(self, rng, col, period=0.28, axis=0):
        self.c = lin(jit(rng, col, 0.04))
        self.p, self.axis = period, axis
        self.seed = int(rng.integers(1 << 30))

    def __call__(self, q):
        u, v, fp = q.u, q.v, q.fp
        s = u if self.axis == 0 else v
        b = 1 + 0.15 * np.sin(s * 2 * np.pi / self.p) * np.clip(self.p / fp / 3 - 0.5, 0, 1)
        b = b * (1 - 0.2 * smooth(0.4, 0.9, fbm(u, v, 1.0, fp, 3, self.seed)))
        return self.c[None, :] * b[:, None], 0.15


# ============================================================================ camera and primitives
class Camera:
    def __init__(self, size, hfov_deg, C, yaw, pitch, roll):
        self.W = self.H = int(size)
        self.f = (size / 2.0) / math.tan(math.radians(hfov_deg) / 2)
        self.cx = self.cy = size / 2.0
        self.C = np.asarray(C, np.float64)
        c, s = math.cos(yaw), math.sin(yaw)
        R0 = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
        cp, sp = math.cos(pitch), math.sin(pitch)
        cr, sr = math.cos(roll), math.sin(roll)
        Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        Ry = np.array([[cr, 0, sr], [0, 1, 0], [-sr, 0, cr]])
        self.R = Ry @ Rx @ R0
        xs = (np.arange(self.W) + 0.5 - self.cx) / self.f
        ys = (np.arange(self.H) + 0.5 - self.cy) / self.f
        X, Y = np.meshgrid(xs, ys)
        R = self.R
        self.Dx = R[0, 0] * X + R[1, 0] * Y + R[2, 0]
        self.Dy = R[0, 1] * X + R[1, 1] * Y + R[2, 1]
        self.Dz = R[0, 2] * X + R[1, 2] * Y + R[2, 2]
        self.Dn = np.sqrt(self.Dx ** 2 + self.Dy ** 2 + self.Dz ** 2)

    def to_cam(self, P):
        return (np.asarray(P, np.float64) - self.C) @ self.R.T

    def project(self, P):
        pc = self.to_cam(P)
        z = pc[:, 2]
        return np.stack([self.f * pc[:, 0] / z + self.cx, self.f * pc[:, 1] / z + self.cy], 1), z

    def backproject(self, u, v, h=0.0):
        d = self.R.T @ np.array([(u - self.cx) / self.f, (v - self.cy) / self.f, 1.0])
        if d[2] >= -1e-9:
            return None
        t = (h - self.C[2]) / d[2]
        return self.C + t * d


class Face:
    """A convex planar polygon with a metric (u, v) frame for texturing."""

    def __init__(self, verts, mat, owner=0, hint=None, e1=None, origin=None, trims=None, cast=True,
                 two_sided=False, data=None):
        V = np.asarray(verts, np.float64)
        n = np.zeros(3)
        for i in range(len(V)):
            a, b = V[i], V[(i + 1) % len(V)]
            n += [(a[1] - b[1]) * (a[2] + b[2]), (a[2] - b[2]) * (a[0] + b[0]), (a[0] - b[0]) * (a[1] + b[1])]
        n /= np.linalg.norm(n)
        if hint is not None and float(n @ np.asarray(hint, np.float64)) < 0:
            n = -n
        self.verts, self.n, self.mat, self.owner = V, n, mat, owner
        self.d = float(n @ V.mean(0))
        if e1 is None:
            e1 = np.array([1.0, 0, 0]) if abs(n[2]) > 0.999 else np.cross([0, 0, 1.0], n)
        e1 = np.asarray(e1, np.float64)
        e1 = e1 - (e1 @ n) * n
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        self.e1, self.e2 = e1, e2
        uv0 = (V - V[0]) @ np.stack([e1, e2], 1)
        if origin is None:
            O = V[0] + e1 * uv0[:, 0].min() + e2 * uv0[:, 1].min()
        else:
            O = np.asarray(origin, np.float64)
            O = O - (O @ n - self.d) * n
        self.O = O
        uv = (V - O) @ np.stack([e1, e2], 1)
        if poly_area(uv) < 0:
            uv = uv[::-1]
        self.uv = uv
        self.umin, self.vmin = uv.min(0)
        self.umax, self.vmax = uv.max(0)
        a = uv
        b = np.roll(uv, -1, axis=0)
        self.edges = [(a[i, 0], a[i, 1], b[i, 0] - a[i, 0], b[i, 1] - a[i, 1]) for i in range(len(uv))]
        self.trims = trims or []
        self.cast, self.two_sided = cast, two_sided
        self.data = data or {}

    def to_uv(self, P):
        return (np.asarray(P) - self.O) @ np.stack([self.e1, self.e2], 1)


class Ellip:
    def __init__(self, c, r, mat, owner=0, ragged=True, cast=True):
        self.c = np.asarray(c, np.float64)
        self.r = np.asarray(r, np.float64)
        self.mat, self.owner, self.ragged, self.cast = mat, owner, ragged, cast


def frame(cx, cy, ang):
    c, s = math.cos(ang), math.sin(ang)
    ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])

    def W(lx, ly, z):
        return np.array([cx + lx * c - ly * s, cy + lx * s + ly * c, z], np.float64)
    return W, ex, ey


def box(cx, cy, ang, hx, hy, z0, z1, top, side, owner=0, chamfer=0.0, cmat=None, cast=True, top_frame=False,
        sides=(0, 1, 2, 3)):
    """Faces of an oriented box (optionally with a chamfered top) and its vertex set."""
    W, ex, ey = frame(cx, cy, ang)
    ez = np.array([0, 0, 1.0])
    cs = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    ch = min(chamfer, 0.45 * min(hx, hy), 0.9 * (z1 - z0))
    zc = z1 - ch
    B = [W(sx * hx, sy * hy, z0) for sx, sy in cs]
    M = [W(sx * hx, sy * hy, zc) for sx, sy in cs]
    T = [W(sx * (hx - ch), sy * (hy - ch), z1) for sx, sy in cs]
    faces = []
    if top is not None:
        faces.append(Face(T, top, owner, hint=ez, e1=ex, origin=W(0, 0, z1) if top_frame else None, cast=cast))
    outs = [ey, -ex, -ey, ex]
    for k in range(4):
        k2 = (k + 1) % 4
        if k not in sides:
            continue
        sm = side[k] if isinstance(side, (list, tuple)) else side
        if sm is not None and zc > z0 + 1e-6:
            faces.append(Face([B[k], B[k2], M[k2], M[k]], sm, owner, hint=outs[k], cast=cast, data={"side": k}))
        if ch > 0:
            faces.append(Face([M[k], M[k2], T[k2], T[k]], cmat or top, owner, hint=outs[k] + ez, cast=cast,
                              data={"side": k}))
    verts = np.array(B + (M if ch > 0 else []) + T)
    return faces, verts


# ============================================================================ scene objects
class Scene:
    def __init__(self, cam, light):
        self.cam, self.light = cam, light
        self.prims = []
        self.instances = []
        self.ground = None
        self.ao = []
        self.obst = []        # world-space convex footprints (2-D) of placed things
        self.lab_hulls = []   # image-space hulls of labelled objects
        self.all_hulls = []   # image-space hulls of every 3-D object
        self.next_owner = 1
        self.kind = ""

    def owner(self):
        o = self.next_owner
        self.next_owner += 1
        return o

    def img_hull(self, verts):
        uv, z = self.cam.project(verts)
        if (z <= NEAR * 2).any():
            return None
        return hull2d(uv)

    def world_free(self, poly, margin=0.0):
        return all(convex_gap(poly, o) > margin for o in self.obst)

    def img_free(self, hull, labelled_only=True, margin=2.0):
        lst = self.lab_hulls if labelled_only else self.all_hulls
        return all(convex_gap(hull, h) > margin for h in lst)

    def in_view(self, hull, min_area=200.0):
        W = self.cam.W
        c = clip_rect(hull, W, W)
        return len(c) >= 3 and poly_area(c) >= min_area


def rect_poly(cx, cy, ang, hx, hy):
    W, _, _ = frame(cx, cy, ang)
    return np.array([W(sx * hx, sy * hy, 0)[:2] for sx, sy in [(1, 1), (-1, 1), (-1, -1), (1, -1)]])


class Layer:
    """A ground layer: a shape with its own material in its local frame."""

    def __init__(self, shape, cx, cy, ang, hx, hy, mat, rough=0.0, seed=0, world_uv=False):
        self.shape, self.cx, self.cy, self.ang, self.hx, self.hy = shape, cx, cy, ang, hx, hy
        self.mat, self.rough, self.seed, self.world_uv = mat, rough, seed, world_uv
        self.rad = np.inf if shape in ("strip", "half") else math.hypot(hx, hy) + 3 * rough + 0.5

    def sdf(self, X, Y):
        c, s = math.cos(self.ang), math.sin(self.ang)
        dx, dy = X - self.cx, Y - self.cy
        lx = dx * c + dy * s
        ly = -dx * s + dy * c
        if self.shape == "rect":
            d = np.maximum(np.abs(lx) - self.hx, np.abs(ly) - self.hy)
        elif self.shape == "strip":
            d = np.abs(ly) - self.hy
        elif self.shape == "circle":
            d = np.hypot(lx, ly) - self.hx
        else:  # half plane ly > 0
            d = -ly
        return d, lx, ly


class Ground:
    def __init__(self, base, rng):
        self.base = base
        self.layers = []
        self.macro = rng.uniform(0.03, 0.1)
        self.tint = lin(pick(rng, [(0.55, 0.5, 0.4), (0.45, 0.45, 0.42), (0.5, 0.52, 0.4)]))
        self.seed = int(rng.integers(1 << 30))

    def shade(self, X, Y, fp):
        col = self._shade(X, Y, fp)
        m = fbm(X, Y, 30.0, fp, 3, self.seed)
        col = col * (1 + self.macro * 1.5 * m)[:, None]
        t = np.clip(fbm(X, Y, 12.0, fp, 3, self.seed + 1) * self.macro * 2.5, 0, 0.25)
        return mixc(col, self.tint[None, :] * col.mean(1, keepdims=True) / max(float(self.tint.mean()), 1e-3), t)

    def _shade(self, X, Y, fp):
        col, _ = self.base(Q(X, Y, fp))
        for L in self.layers:
            if np.isfinite(L.rad):
                pre = np.nonzero((np.abs(X - L.cx) < L.rad) & (np.abs(Y - L.cy) < L.rad))[0]
            else:
                pre = np.arange(len(X))
            if len(pre) == 0:
                continue
            x, y, f = X[pre], Y[pre], fp[pre]
            d, lx, ly = L.sdf(x, y)
            if L.rough > 0:
                d = d + L.rough * fbm(x, y, L.rough * 5, f, 3, L.seed)
            cov = np.clip(0.5 - d / f, 0, 1).astype(np.float32)
            sel = np.nonzero(cov > 0)[0]
            if len(sel) == 0:
                continue
            if L.world_uv:
                qq = Q(x[sel], y[sel], f[sel])
            else:
                qq = Q(lx[sel].astype(np.float32), ly[sel].astype(np.float32), f[sel])
            c2, _ = L.mat(qq)
            ii = pre[sel]
            col[ii] = col[ii] + (c2 - col[ii]) * cov[sel, None]
        return col


# ============================================================================ scene builders
def make_qr(rng):
    ecs = [qrcode.constants.ERROR_CORRECT_L, qrcode.constants.ERROR_CORRECT_M,
           qrcode.constants.ERROR_CORRECT_Q, qrcode.constants.ERROR_CORRECT_H]
    alpha = "ABCDEFGHJKLMNPQRSTUVWXYZ0123456789"
    ver = int(rng.integers(1, 4))
    n = int(rng.integers(3, 9))
    text = pick(rng, ["N", "D", "AL", "UAV", "DOCK", "P"]) + "".join(alpha[int(i)] for i in rng.integers(0, len(alpha), n))
    text = text[:10]
    qr = qrcode.QRCode(version=ver, error_correction=pick(rng, ecs), box_size=1, border=0)
    qr.add_data(text)
    qr.make(fit=False)
    return np.array(qr.get_matrix(), bool)


def nest_colour(rng):
    r = rng.random()
    if r < 0.55:
        c = (rng.uniform(0.86, 0.94),) * 3
    elif r < 0.8:
        c = (rng.uniform(0.70, 0.84),) * 3
    else:
        g = rng.uniform(0.84, 0.92)
        c = (g, g * rng.uniform(0.96, 0.99), g * rng.uniform(0.84, 0.92))
    return jit(rng, c, 0.015)


def build_nest(sc, rng, x, y, z0, ang, L, Wd, h, with_qr, pad_margin=0.5):
    """Prims and the Nest (+ QRcode) instance(s) of a docking box standing at (x, y, z0): an optional dark
    plinth, the body, an optional separate lid slab, the lid with the printed code, a GNSS puck and an
    antenna mast. Returns (prims, nest owner, top height including the mast)."""
    owner = sc.owner()
    prims, pieces = [], []
    col = nest_colour(rng)
    side = NestSide(rng, col)
    chamfer = rng.uniform(0.015, min(0.08, 0.15 * h)) if rng.random() < 0.5 else 0.0
    slab = rng.random() < 0.45
    lo = rng.uniform(0.005, 0.035) if slab else 0.0
    lt = rng.uniform(0.03, 0.08) if slab else 0.0
    plinth = rng.random() < 0.3
    ph = rng.uniform(0.04, 0.12) if plinth else 0.0
    zb = z0 + ph
    if plinth:
        po = rng.uniform(0.02, 0.06)
        dark = Plain(rng, jit(rng, (0.25, 0.25, 0.26), 0.1), 0.05)
        f, v = box(x, y, ang, L / 2 + po, Wd / 2 + po, z0, zb, dark, dark, owner)
        prims += f
        pieces.append(v)
    ch = min(chamfer, 0.8 * lt) if slab else chamfer
    ax, ay = L / 2 + lo - ch, Wd / 2 + lo - ch
    qd = lid_qr_layout(sc, rng, ax, ay) if with_qr else None
    lid = NestLid(rng, col, ax, ay, qd)
    edge = Plain(rng, col, 0.02, 0.3, 0.05)
    if slab:
        f, v = box(x, y, ang, L / 2, Wd / 2, zb, z0 + h - lt, None, side, owner)
        prims += f
        pieces.append(v)
        f, v = box(x, y, ang, L / 2 + lo, Wd / 2 + lo, z0 + h - lt, z0 + h, lid, side, owner, chamfer=ch,
                   cmat=edge, top_frame=True)
        prims += f
        pieces.append(v)
    else:
        f, v = box(x, y, ang, L / 2, Wd / 2, zb, z0 + h, lid, side, owner, chamfer=ch, cmat=edge, top_frame=True)
        prims += f
        pieces.append(v)
    lid_face = [p for p in prims if p.mat is lid][0]
    sc.instances.append(dict(cat=CAT_NEST, owner=owner, pieces=pieces))
    if qd is not None:
        sc.instances.append(qr_instance(x, y, ang, z0 + h, qd, lid_face, lid))
    W, ex, ey = frame(x, y, ang)
    prims += gnss_puck(rng, W, ang, ax, ay, z0, h, qd, owner)
    mast, mast_top = nest_mast(sc, rng, W, ang, ax, ay, L, Wd, z0, h, pad_margin)
    prims += mast
    sc.ao.append((x, y, ang, L / 2, Wd / 2, 0.12, 0.45))
    return prims, owner, max(z0 + h + 0.06, mast_top or 0)


def lid_qr_layout(sc, rng, ax, ay):
    """A QR symbol and its size, rotation and position on a lid of half extents (ax, ay), clear of the rim;
    None when no size fits."""
    M = make_qr(rng)
    N = M.shape[0]
    short = 2 * min(ax, ay)
    frac = rng.uniform(0.15, 0.45)
    qz = int(rng.integers(1, 5))
    rim_margin = 0.02
    for _ in range(20):
        qside = frac * short
        qs = qside * (N + 2 * qz) / N
        phi = (int(rng.integers(4)) * np.pi / 2 + rng.normal(0, 0.03)) if rng.random() < 0.65 else rng.uniform(0, 2 * np.pi)
        ext = qs / 2 * (abs(math.cos(phi)) + abs(math.sin(phi)))
        rx, ry = ax - rim_margin - ext, ay - rim_margin - ext
        if rx >= 0 and ry >= 0:
            break
        frac *= 0.9
    else:
        rx = ry = -1
    if rx < 0:
        return None
    return dict(M=M, q=qside, qs=qs, phi=phi, cx=rng.uniform(-rx, rx), cy=rng.uniform(-ry, ry),
                white=jit(rng, (rng.uniform(0.88, 0.96),) * 3, 0.01), dark=(rng.uniform(0.02, 0.1),) * 3,
                owner=sc.owner())


def qr_instance(x, y, ang, ztop, qd, lid_face, lid):
    """The QRcode instance: the module square of qd on the lid plane at height ztop."""
    W, ex, ey = frame(x, y, ang)
    c, s = math.cos(qd["phi"]), math.sin(qd["phi"])
    corners = []
    for su, sv in [(1, 1), (-1, 1), (-1, -1), (1, -1)]:
        su, sv = su * qd["q"] / 2, sv * qd["q"] / 2
        corners.append(W(qd["cx"] + su * c - sv * s, qd["cy"] + su * s + sv * c, ztop))
    return dict(cat=CAT_QR, owner=qd["owner"], pieces=[np.array(corners)], lid=lid_face, lidmat=lid)


def gnss_puck(rng, W, ang, ax, ay, z0, h, qd, owner):
    """Sometimes a GNSS puck on the lid, clear of the code (part of the nest); returns its prims."""
    if rng.random() < 0.3 and min(ax, ay) > 0.25:
        pr = rng.uniform(0.05, 0.08)
        for _ in range(10):
            px, py = rng.uniform(-ax + pr + 0.05, ax - pr - 0.05), rng.uniform(-ay + pr + 0.05, ay - pr - 0.05)
            if qd is None or math.hypot(px - qd["cx"], py - qd["cy"]) > qd["qs"] * 0.75 + pr + 0.02:
                p = W(px, py, 0)
                pm = Plain(rng, pick(rng, [(0.2, 0.2, 0.21), (0.85, 0.85, 0.83)]), 0.03)
                f, _ = box(p[0], p[1], ang, pr, pr, z0 + h, z0 + h + rng.uniform(0.02, 0.05), pm, pm, owner)
                return f
    return []


def nest_mast(sc, rng, W, ang, ax, ay, L, Wd, z0, h, pad_margin):
    """Sometimes a thin antenna / weather mast on a lid corner or beside the box (not part of the nest
    label). Returns (prims, mast top height or None)."""
    if not (rng.random() < 0.45 and sc.alt - (z0 + h) > 2.0):
        return [], None
    prims = []
    mw = rng.uniform(0.012, 0.025)
    mh = min(rng.uniform(0.3, 1.4), sc.alt - (z0 + h) - 1.5)
    mm = Plain(rng, pick(rng, [(0.8, 0.8, 0.8), (0.3, 0.3, 0.3), (0.6, 0.6, 0.62)]), 0.03, spec=0.2)
    if rng.random() < 0.5:  # on a lid corner
        sx, sy = pick(rng, [1, -1]), pick(rng, [1, -1])
        px, py = sx * (ax - 0.06), sy * (ay - 0.06)
        zz = z0 + h
    else:                   # beside the box
        sx, sy = pick(rng, [1, -1]), pick(rng, [1, -1])
        px, py = sx * (L / 2 + min(rng.uniform(0.15, 0.4), max(pad_margin - 0.06, 0.08))), sy * rng.uniform(0, Wd / 2)
        zz = z0
    p = W(px, py, 0)
    f, _ = box(p[0], p[1], ang, mw, mw, zz, zz + mh, mm, mm, 0)
    prims += f
    tw = rng.uniform(0.04, 0.09)
    f, _ = box(p[0], p[1], ang + rng.uniform(0, 1), tw, tw * rng.uniform(0.3, 1), zz + mh, zz + mh + rng.uniform(0.02, 0.06),
               mm, mm, 0)
    prims += f
    return prims, zz + mh + 0.06


def build_flat_house(sc, rng, cx, cy, ang, w, d, hw, owner, kind):
    prims, pieces = [], []
    W, ex, ey = frame(cx, cy, ang)
    ez = np.array([0, 0, 1.0])
    hp = rng.uniform(0.2, 1.0) if rng.random() < 0.8 else 0.0
    pt = rng.uniform(0.18, 0.35)
    wall = Wall(rng, hw + hp, pick(rng, ["plaster", "cladding", "plaster", "brick"]) if kind != "industrial"
                else pick(rng, ["cladding", "cladding", "plaster"]))
    roof = FlatRoof(rng)
    coping = Plain(rng, jit(rng, pick(rng, [(0.75, 0.75, 0.74), (0.6, 0.6, 0.6), (0.45, 0.45, 0.46)]), 0.05), 0.05)
    ztop = hw + hp
    cs = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    hx, hy = w / 2, d / 2
    Bo = [W(sx * hx, sy * hy, 0) for sx, sy in cs]
    To = [W(sx * hx, sy * hy, ztop) for sx, sy in cs]
    outs = [ey, -ex, -ey, ex]
    for k in range(4):
        k2 = (k + 1) % 4
        prims.append(Face([Bo[k], Bo[k2], To[k2], To[k]], wall, owner, hint=outs[k], origin=Bo[k2] if k % 2 == 0 else Bo[k2]))
    pieces.append(np.array(Bo + To))
    if hp > 0:
        ix, iy = hx - pt, hy - pt
        Ti = [W(sx * ix, sy * iy, ztop) for sx, sy in cs]
        Ri = [W(sx * ix, sy * iy, hw) for sx, sy in cs]
        for k in range(4):
            k2 = (k + 1) % 4
            prims.append(Face([To[k], To[k2], Ti[k2], Ti[k]], coping, owner, hint=ez))
            prims.append(Face([Ri[k], Ri[k2], Ti[k2], Ti[k]], wall if rng.random() < 0.5 else coping, owner,
                              hint=-outs[k], cast=True))
        prims.append(Face(Ri, roof, owner, hint=ez, e1=ex, origin=W(-ix, -iy, hw), data={"ao_rect": True}))
        inner = (ix, iy, hw)
    else:
        prims.append(Face(To, roof, owner, hint=ez, e1=ex, origin=W(-hx, -hy, ztop)))
        inner = (hx, hy, ztop)
    return prims, pieces, inner, ztop


def build_pitched_house(sc, rng, cx, cy, ang, w, d, hw, owner, roof_kind, pitch, over, roofmat, wall,
                        wing=None):
    """Gable or hip roof house; ridge along local x (w >= d for hip)."""
    prims, pieces = [], []
    W, ex, ey = frame(cx, cy, ang)
    ez = np.array([0, 0, 1.0])
    tp = math.tan(pitch)
    hx, hy = w / 2, d / 2
    ze = hw - over * tp
    zr = hw + hy * tp
    fas = rng.uniform(0.12, 0.22)
    fasm = Plain(rng, pick(rng, [(0.9, 0.9, 0.88), (0.35, 0.25, 0.18), (0.3, 0.3, 0.3), (0.6, 0.6, 0.58)]), 0.04)
    cs = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    Bw = [W(sx * hx, sy * hy, 0) for sx, sy in cs]
    Tw = [W(sx * hx, sy * hy, hw) for sx, sy in cs]
    outs = [ey, -ex, -ey, ex]
    origins = [Bw[1], Bw[2], Bw[3], Bw[0]]
    for k in range(4):
        k2 = (k + 1) % 4
        prims.append(Face([Bw[k], Bw[k2], Tw[k2], Tw[k]], wall, owner, hint=outs[k], origin=origins[k]))
    pieces.append(np.array(Bw + Tw))
    ey_ = hy + over
    if roof_kind == "gable":
        ex_ = hx
        E = [W(sx * ex_, sy * ey_, ze) for sx, sy in cs]
        F = [W(sx * ex_, sy * ey_, ze - fas) for sx, sy in cs]
        R1, R2 = W(hx, 0, zr), W(-hx, 0, zr)
        f1 = Face([E[1], E[0], R1, R2], roofmat, owner, hint=ey + ez)
        f2 = Face([E[3], E[2], R2, R1], roofmat, owner, hint=-ey + ez)
        for f in (f1, f2):
            f.trims = [(tuple(f.to_uv(R1)), tuple(f.to_uv(R2)))]
        prims += [f1, f2]
        prims.append(Face([F[1], F[0], E[0], E[1]], fasm, owner, hint=ey))
        prims.append(Face([F[3], F[2], E[2], E[3]], fasm, owner, hint=-ey))
        # gable ends: pentagons in the end wall planes, textured like the wall below
        prims.append(Face([F[0], F[3], E[3], R1, E[0]], wall, owner, hint=ex, origin=origins[3]))
        prims.append(Face([F[2], F[1], E[1], R2, E[2]], wall, owner, hint=-ex, origin=origins[1]))
        pieces.append(np.array(E + F + [R1, R2]))
        ridge_pts = (R1, R2)
    else:  # hip
        ex_ = hx + over
        rl = max(w - d, 0.0)
        E = [W(sx * ex_, sy * ey_, ze) for sx, sy in cs]
        F = [W(sx * ex_, sy * ey_, ze - fas) for sx, sy in cs]
        R1, R2 = W(rl / 2, 0, zr), W(-rl / 2, 0, zr)
        if rl > 1e-3:
            f1 = Face([E[1], E[0], R1, R2], roofmat, owner, hint=ey + ez)
            f2 = Face([E[3], E[2], R2, R1], roofmat, owner, hint=-ey + ez)
        else:
            f1 = Face([E[1], E[0], R1], roofmat, owner, hint=ey + ez)
            f2 = Face([E[3], E[2], R1], roofmat, owner, hint=-ey + ez)
        f3 = Face([E[0], E[3], R1], roofmat, owner, hint=ex + ez)
        f4 = Face([E[2], E[1], R2], roofmat, owner, hint=-ex + ez)
        for f in (f1, f2, f3, f4):
            tr = [(E[0], R1), (E[3], R1), (E[1], R2), (E[2], R2)]
            if rl > 1e-3:
                tr.append((R1, R2))
            f.trims = [(tuple(f.to_uv(a)), tuple(f.to_uv(b))) for a, b in tr]
        prims += [f1, f2, f3, f4]
        for k in range(4):
            k2 = (k + 1) % 4
            prims.append(Face([F[k], F[k2], E[k2], E[k]], fasm, owner, hint=outs[k]))
        pieces.append(np.array(E + F + [R1, R2]))
        ridge_pts = (R1, R2)
    return prims, pieces, zr, ridge_pts


# ---------------------------------------------------------------------------- lighting
class Light:
    pass


def make_light(rng):
    L = Light()
    r = rng.random()
    if r < 0.22:
        L.kind = "overcast"
        el = rng.uniform(30, 70)
        L.sun = np.array([1.0, 1.0, 1.0]) * rng.uniform(0.0, 0.25)
        L.sky = np.array([1.0, 1.0, 1.03]) * rng.uniform(0.8, 1.0)
    elif r < 0.42:
        L.kind = "evening"
        el = rng.uniform(7, 24)
        L.sun = np.array([1.0, rng.uniform(0.7, 0.85), rng.uniform(0.45, 0.65)]) * rng.uniform(0.9, 1.2)
        L.sky = np.array([0.18, 0.20, 0.25]) * rng.uniform(0.8, 1.25)
    else:
        L.kind = "sun"
        el = rng.uniform(22, 75)
        L.sun = np.array([1.0, 0.97, 0.92]) * rng.uniform(0.9, 1.1)
        L.sky = np.array([0.22, 0.25, 0.31]) * rng.uniform(0.75, 1.35)
    az = rng.uniform(0, 2 * np.pi)
    e = math.radians(el)
    L.s = np.array([math.cos(az) * math.cos(e), math.sin(az) * math.cos(e), math.sin(e)])
    L.el = el
    return L


# ---------------------------------------------------------------------------- layout
def sample_alt(rng):
    r = rng.random()
    if r < 0.08:
        return rng.uniform(2.0, 5.0)
    if r < 0.86:
        return rng.uniform(5.0, 25.0)
    return rng.uniform(25.0, 40.0)


class Layout:
    """State shared by the steps that lay out one scene: the generator, the scene and its camera, the
    frame's ground centre gc and half-width R0, the grid direction and what has been placed so far."""

    def __init__(self, rng, sc, size, grid):
        self.rng, self.sc, self.cam = rng, sc, sc.cam
        self.kind, self.alt = sc.kind, sc.alt
        self.S = float(size)
        self.gc = sc.cam.backproject(self.S / 2, self.S / 2, 0.0)
        self.R0 = sc.alt * math.tan(math.radians(sc.hfov) / 2)
        self.grid = grid
        self.base = self.g = None     # ground base material and the Ground
        self.roads = []               # (px, py, a, half width incl. kerb and sidewalk, Road)
        self.drives = []              # driveways long enough for a car: (mx, my, a, length)
        self.want_qr = False
        self.roof_nest_done = True

    def seedi(self):
        return int(self.rng.integers(1 << 30))


def make_scene(rng, size):
    """One random scene. The steps draw from rng in this order: camera and light, ground, area layers and
    paths, roads, the nest mode, a ground nest, houses (perhaps with the nest on a flat roof), a ground nest
    when no roof took it, hard negatives, cars, hedges / fences / walls, trees and shrubs."""
    sc = make_camera_and_light(rng, size)
    lay = Layout(rng, sc, size, rng.uniform(0, np.pi))
    lay_ground(lay)
    lay_area_layers(lay)
    lay_paths(lay)
    lay_roads(lay)
    nest_mode = choose_nest_mode(lay)
    if nest_mode == "ground":
        place_ground_nest(lay)
    lay.roof_nest_done = nest_mode != "roof"
    place_houses(lay, nest_mode == "roof")
    if not lay.roof_nest_done:      # no flat roof could take the nest: put it on the ground
        place_ground_nest(lay)
    place_hard_negatives(lay)
    place_cars(lay)
    place_fences(lay)
    place_trees(lay)
    return sc


def make_camera_and_light(rng, size):
    """The Scene with its camera (field of view, altitude, yaw, pitch, roll), its light and its kind."""
    hfov = rng.uniform(35, 50)
    alt = sample_alt(rng)
    yaw = rng.uniform(0, 2 * np.pi)
    pitch = math.radians(float(np.clip(rng.normal(0, 3.5), -8, 8)))
    roll = math.radians(float(np.clip(rng.normal(0, 3.5), -8, 8)))
    cam = Camera(size, hfov, (0.0, 0.0, alt), yaw, pitch, roll)
    sc = Scene(cam, make_light(rng))
    sc.kind = pick(rng, ["suburb"] * 34 + ["rural"] * 18 + ["industrial"] * 16 + ["urban"] * 17 + ["open"] * 15)
    sc.alt, sc.hfov = alt, hfov
    return sc


# ---------------------------------------------------------------------------- ground and roads
def lay_ground(lay):
    """The ground base material of the scene kind and the Ground."""
    rng, kind = lay.rng, lay.kind
    if kind == "suburb":
        base = Grass(rng)
    elif kind == "rural":
        base = Field(rng)
    elif kind == "industrial":
        base = pick(rng, [Asphalt(rng), Concrete(rng), Gravel(rng)])
    elif kind == "urban":
        base = pick(rng, [Pavers(rng), Concrete(rng), Grass(rng), Pavers(rng, "slab")])
    else:
        base = pick(rng, [Dirt(rng), Sand(rng), Gravel(rng), Grass(rng, rng.uniform(0.3, 1.0)), Field(rng, "meadow"),
                          Dirt(rng)])
    lay.base = base
    lay.g = lay.sc.ground = Ground(base, rng)


def lay_area_layers(lay):
    """Area layers: fields with tracks (rural), lawns, yards and lots (other kinds)."""
    rng, kind, g, gc, R0, grid = lay.rng, lay.kind, lay.g, lay.gc, lay.R0, lay.grid
    if kind == "rural":
        for _ in range(int(rng.integers(0, 3))):
            a = grid + pick(rng, [0, np.pi / 2]) + rng.normal(0, 0.05)
            off = rng.uniform(-1, 1) * R0
            px, py = gc[0] - math.sin(a) * off, gc[1] + math.cos(a) * off
            g.layers.append(Layer("half", px, py, a, 0, 0, Field(rng), rough=0.0, world_uv=True))
            tr = Road(rng, rng.uniform(1.2, 2.0), 0, 0, rural=True)
            g.layers.append(Layer("strip", px, py, a, 0, tr.hw, tr, rough=0.15, seed=lay.seedi()))
    if kind in ("urban", "industrial", "open", "suburb"):
        for _ in range(int(rng.integers(0, 4))):
            p = gc[:2] + rng.uniform(-1.2, 1.2, 2) * R0
            hx, hy = rng.uniform(2, 12), rng.uniform(2, 10)
            m = pick(rng, [Grass(rng), Dirt(rng), Gravel(rng), Concrete(rng), Pavers(rng), Asphalt(rng)]) \
                if kind != "suburb" else pick(rng, [Grass(rng), Dirt(rng), Gravel(rng), Pavers(rng)])
            shape = "rect" if rng.random() < 0.7 else "circle"
            rough = 0.0 if shape == "rect" and not isinstance(m, (Dirt, Grass)) else rng.uniform(0.1, 0.8)
            g.layers.append(Layer(shape, p[0], p[1], grid + rng.normal(0, 0.05), hx, hy, m, rough=rough,
                                  seed=lay.seedi(), world_uv=isinstance(m, (Grass, Dirt))))


def lay_paths(lay):
    """Paths (gravel, pavers, trodden dirt); none in industrial scenes."""
    rng, gc, R0, grid = lay.rng, lay.gc, lay.R0, lay.grid
    for _ in range(int(rng.integers(0, 3)) if lay.kind != "industrial" else 0):
        p = gc[:2] + rng.uniform(-1.0, 1.0, 2) * R0
        a = grid + pick(rng, [0, np.pi / 2]) + rng.normal(0, 0.04) if rng.random() < 0.7 else rng.uniform(0, np.pi)
        m = pick(rng, [Pavers(rng), Gravel(rng), Dirt(rng), Concrete(rng, None, rng.uniform(0.6, 1.2))])
        rough = rng.uniform(0.03, 0.15) if isinstance(m, (Gravel, Dirt)) else 0.0
        lay.g.layers.append(Layer("rect", p[0], p[1], a, rng.uniform(3, 20), rng.uniform(0.4, 1.1), m, rough=rough,
                                  seed=lay.seedi()))


def lay_roads(lay):
    """Up to two roads along the grid directions (ground strips and world obstacles)."""
    rng, kind, sc, gc, R0 = lay.rng, lay.kind, lay.sc, lay.gc, lay.R0
    pr = {"suburb": 0.75, "urban": 0.6, "industrial": 0.5, "rural": 0.35, "open": 0.25}[kind]
    for ri in range(2):
        if rng.random() > (pr if ri == 0 else pr * 0.3):
            continue
        a = lay.grid + (np.pi / 2 if ri else 0) + rng.normal(0, 0.03)
        if kind in ("rural", "open"):
            rd = Road(rng, rng.uniform(1.5, 3.0), 0, 0, rural=rng.random() < 0.6)
        else:
            rd = Road(rng, rng.uniform(2.6, 4.2), rng.uniform(0.15, 0.3) if rng.random() < 0.8 else 0,
                      rng.uniform(1.2, 2.6) if rng.random() < 0.75 else 0)
        tot = rd.hw + rd.kw + rd.sw
        # the road's near edge runs somewhere between the frame centre and well outside the frame
        off = pick(rng, [1, -1]) * (tot * rng.uniform(0.6, 1.1) + rng.uniform(0.0, 1.3) * R0)
        px, py = gc[0] - math.sin(a) * off, gc[1] + math.cos(a) * off
        lay.g.layers.append(Layer("strip", px, py, a, 0, tot, rd))
        lay.roads.append((px, py, a, tot, rd))
        sc.obst.append(rect_poly(px, py, a, 400.0, tot + 0.3))


def push_off_roads(lay, cx, cy, ang, hx, hy, margin):
    """Move a rectangle's centre out of every road corridor it overlaps (along the road normal)."""
    for (px, py, a, tot, _) in lay.roads:
        nx, ny = -math.sin(a), math.cos(a)
        sd = (cx - px) * nx + (cy - py) * ny
        ext = hx * abs(math.sin(ang - a)) + hy * abs(math.cos(ang - a))
        need = tot + 0.3 + ext + margin
        if abs(sd) < need:
            sgn = 1.0 if sd >= 0 else -1.0
            shift = sgn * (need + lay.rng.uniform(0.05, 3.0)) - sd
            cx, cy = cx + nx * shift, cy + ny * shift
    return cx, cy


# ---------------------------------------------------------------------------- nest placement
def choose_nest_mode(lay):
    """'none', 'ground' or 'roof' (on a flat roof); also decides lay.want_qr."""
    rng = lay.rng
    nest_mode = "none"
    if rng.random() < 0.75:
        nest_mode = "roof" if (lay.kind in ("industrial", "urban", "suburb") and lay.alt > 9 and rng.random() < 0.3) \
            else "ground"
    lay.want_qr = rng.random() < 0.75
    return nest_mode


def nest_dims(rng, max_h):
    L = rng.uniform(0.6, 2.5) if rng.random() < 0.8 else rng.uniform(0.6, 1.2)
    Wd = L * rng.uniform(0.6, 1.0)
    h = min(rng.uniform(0.3, 1.0), max_h)
    return L, Wd, h


def place_ground_nest(lay):
    """A nest on the ground (on a slab, a flush pad or bare), clear of roads and everything placed so far
    in the world and in the image. Returns whether one was placed."""
    rng, sc, cam, S, alt = lay.rng, lay.sc, lay.cam, lay.S, lay.alt
    for _ in range(30):
        if rng.random() < 0.8:
            u, v = rng.uniform(0.15, 0.85, 2) * S
        else:
            u, v = rng.uniform(-0.05, 1.05, 2) * S
        p = cam.backproject(u, v, 0.0)
        if p is None:
            continue
        max_h = alt - 0.9
        if max_h < 0.3:
            return False
        L, Wd, h = nest_dims(rng, max_h)
        ang = rng.uniform(0, 2 * np.pi) if rng.random() < 0.6 else lay.grid + rng.normal(0, 0.1)
        padm = rng.uniform(0.2, 1.0)
        pad_kind = pick(rng, ["slab"] * 5 + ["flush"] * 4 + ["none"])
        ph = rng.uniform(0.05, 0.18) if pad_kind == "slab" else 0.0
        if h + ph > max_h:
            h = max_h - ph
            if h < 0.25:
                continue
        px_, py_ = push_off_roads(lay, p[0], p[1], ang, L / 2 + padm + 0.3, Wd / 2 + padm + 0.3, 0.3)
        p = np.array([px_, py_, 0.0])
        uv_, _ = cam.project(p[None, :])
        if not (-0.05 * S < uv_[0, 0] < 1.05 * S and -0.05 * S < uv_[0, 1] < 1.05 * S):
            continue
        poly = rect_poly(p[0], p[1], ang, L / 2 + padm + 0.3, Wd / 2 + padm + 0.3)
        if not sc.world_free(poly, 0.3):
            continue
        prims, owner, top = build_nest(sc, rng, p[0], p[1], ph, ang, L, Wd, h, lay.want_qr, padm)
        nverts = np.concatenate([q for inst in sc.instances if inst["owner"] == owner for q in inst["pieces"]])
        hull = sc.img_hull(nverts)
        if hull is None or not sc.img_free(hull, False, 2.0):
            sc.instances = [i for i in sc.instances if i["owner"] != owner
                            and not (i["cat"] == CAT_QR and any(i["lid"] is f for f in prims))]
            continue
        add_nest_pad(lay, p, ang, L, Wd, padm, ph, pad_kind)
        sc.prims += prims
        sc.obst.append(poly)
        sc.lab_hulls.append(hull)
        sc.all_hulls.append(hull)
        return True
    return False


def add_nest_pad(lay, p, ang, L, Wd, padm, ph, pad_kind):
    """The pad under a ground nest (a raised slab or a flush ground layer), perhaps with box markings."""
    rng, sc, g = lay.rng, lay.sc, lay.g
    if pad_kind == "slab":
        pm = Concrete(rng, None, rng.uniform(0.8, 2.0))
        f, pv = box(p[0], p[1], ang, L / 2 + padm, Wd / 2 + padm, 0, ph, pm, pm, 0)
        sc.prims += f
        sc.ao.append((p[0], p[1], ang, L / 2 + padm, Wd / 2 + padm, 0.1, 0.3))
    elif pad_kind == "flush":
        pm = pick(rng, [Concrete(rng, None, rng.uniform(0.8, 2.0)), Pavers(rng), Gravel(rng)])
        g.layers.append(Layer("rect", p[0], p[1], ang, L / 2 + padm, Wd / 2 + padm, pm))
    if rng.random() < 0.3 and pad_kind != "none":
        mk = Markings(rng, max(L, Wd) / 2 + padm)
        mk.kind = "box"
        g.layers.append(Layer("rect", p[0], p[1], ang, L / 2 + padm * 0.98, Wd / 2 + padm * 0.98, mk))


def place_roof_nest(lay, cx, cy, ang, ix, iy, zr, ztop, prims, items):
    """Try to stand the nest on a flat roof (inner half extents ix, iy at height zr, parapet top ztop),
    seen well inside the frame; adds its prims to the house's prims and its footprint to items."""
    rng, sc, cam, S = lay.rng, lay.sc, lay.cam, lay.S
    max_h = lay.alt - zr - 1.0
    if max_h < 0.3:
        return
    hp_here = ztop - zr
    inset = hp_here * 0.95 + 0.35
    for _ in range(20):
        L, Wd, h = nest_dims(rng, max_h)
        if L / 2 + inset < ix and Wd / 2 + inset < iy:
            break
        L, Wd = L * 0.7, Wd * 0.7
    if not (L / 2 + inset < ix and Wd / 2 + inset < iy and L >= 0.6):
        return
    nang = rng.uniform(0, 2 * np.pi) if rng.random() < 0.3 else rng.normal(0, 0.05)
    ext = 0.5 * (L * abs(math.cos(nang)) + Wd * abs(math.sin(nang)))
    eyt = 0.5 * (L * abs(math.sin(nang)) + Wd * abs(math.cos(nang)))
    Wf, _, _ = frame(cx, cy, ang)
    found = False
    for _k in range(25 if ext + inset < ix and eyt + inset < iy else 0):
        lx = rng.uniform(-(ix - inset - ext), ix - inset - ext)
        ly = rng.uniform(-(iy - inset - eyt), iy - inset - eyt)
        npnt = Wf(lx, ly, zr)
        uvn, _ = cam.project(npnt[None, :])
        if 0.1 * S < uvn[0, 0] < 0.9 * S and 0.1 * S < uvn[0, 1] < 0.9 * S:
            found = True
            break
    if not found:
        return
    nprims, nown, ntop = build_nest(sc, rng, npnt[0], npnt[1], zr, ang + nang, L, Wd, h, lay.want_qr)
    prims += nprims
    items.append((lx, ly, ext + 0.3, eyt + 0.3, True))
    lay.roof_nest_done = True
    nverts = np.concatenate([q for inst in sc.instances if inst["owner"] == nown for q in inst["pieces"]])
    nh = sc.img_hull(nverts)
    if nh is not None:
        sc.lab_hulls.append(nh)


# ---------------------------------------------------------------------------- houses
def place_houses(lay, must_have):
    """Houses (must_have: the nest wants a flat roof): up to 1-8 seen in the frame, each clear of the roads,
    of the other objects in the world and of the labelled objects in the image, with their roof items and
    driveways."""
    rng, sc, kind = lay.rng, lay.sc, lay.kind
    has_houses = rng.random() < {"suburb": 0.97, "rural": 0.95, "industrial": 0.97, "urban": 0.97, "open": 0.6}[kind]
    if must_have:
        has_houses = True
    target = int(rng.integers(1, 9)) if has_houses else 0
    placed_visible = 0
    tries = 0
    shrink = 1.0
    while placed_visible < target and tries < 90:
        tries += 1
        first = tries <= 10
        dims = house_dims(lay, shrink)
        if dims is None:
            continue
        w, d, hw, rk, pitch, over = dims
        site, smaller = house_site(lay, first or not lay.roof_nest_done, w, d, over)
        if site is None:
            if smaller:
                shrink = max(shrink * 0.94, 0.35)
            continue
        cx, cy, ang, poly = site
        owner = sc.owner()
        prims, pieces, inner, ztop, wing = build_house(lay, rk, cx, cy, ang, w, d, hw, pitch, over, owner)
        allv = np.concatenate(pieces)
        hull = sc.img_hull(allv)
        if hull is None or not sc.img_free(hull, labelled_only=True, margin=2.0):
            continue
        if not sc.img_free(hull, labelled_only=False, margin=1.0):
            continue
        vis = sc.in_view(hull, 300.0)
        if not vis and (tries < 60 or not lay.roof_nest_done):
            shrink = max(shrink * 0.97, 0.35)
            continue
        if rk == "flat":    # roof items for flat roofs (all inside the silhouette)
            ix, iy, zr = inner
            items = []
            if not lay.roof_nest_done and vis:
                place_roof_nest(lay, cx, cy, ang, ix, iy, zr, ztop, prims, items)
            add_roof_items(lay, cx, cy, ang, ix, iy, zr, owner, hull, prims, items)
        sc.prims += prims
        sc.instances.append(dict(cat=CAT_HOUSE, owner=owner, pieces=pieces))
        sc.obst.append(poly)
        if wing is not None:
            sc.obst.append(wing)
        sc.lab_hulls.append(hull)
        sc.all_hulls.append(hull)
        sc.ao.append((cx, cy, ang, w / 2, d / 2, 0.6, 0.35))
        if vis:
            placed_visible += 1
        add_driveway(lay, cx, cy, w)


def house_dims(lay, shrink):
    """(w, d, hw, roof kind, pitch, eave overhang) of a house of the scene kind, w >= d, scaled by shrink
    (a flat roof of at least 6 x 5 m while the nest waits for one); None if it cannot fit below the camera."""
    rng, kind, alt = lay.rng, lay.kind, lay.alt
    if kind == "suburb":
        w, d, hw = rng.uniform(7, 14), rng.uniform(6, 10), rng.uniform(2.6, 6.0)
        rk = pick(rng, ["gable", "gable", "hip", "hip", "flat"])
    elif kind == "rural":
        if rng.random() < 0.4:
            w, d, hw = rng.uniform(12, 28), rng.uniform(8, 15), rng.uniform(3.5, 7.0)
            rk = "gable"
        else:
            w, d, hw = rng.uniform(7, 13), rng.uniform(6, 10), rng.uniform(2.6, 6.0)
            rk = pick(rng, ["gable", "gable", "hip", "flat"])
    elif kind == "industrial":
        w, d, hw = rng.uniform(12, 40), rng.uniform(10, 25), rng.uniform(4, 10)
        rk = pick(rng, ["flat"] * 6 + ["gable"])
    elif kind == "urban":
        w, d, hw = rng.uniform(8, 22), rng.uniform(8, 16), rng.uniform(5, 15)
        rk = pick(rng, ["flat", "flat", "flat", "gable", "hip"])
    else:
        w, d, hw = rng.uniform(4, 9), rng.uniform(3.5, 7), rng.uniform(2.4, 4.0)
        rk = pick(rng, ["gable", "flat", "hip"])
    w, d = max(w * shrink, 4.0), max(d * shrink, 3.5)
    if not lay.roof_nest_done:
        rk = "flat"
        w, d = max(w, 6.0), max(d, 5.0)
    if d > w:
        w, d = d, w
    pitch = math.radians(rng.uniform(18, 45) if (kind != "industrial" and not (kind == "rural" and w > 12))
                         else rng.uniform(8, 20))
    over = rng.uniform(0.15, 0.6) if rng.random() < 0.85 else 0.05
    roof_h = (d / 2 * math.tan(pitch)) if rk != "flat" else 1.0
    if hw + roof_h > alt - 1.5:
        hw = alt - 1.5 - roof_h
        if hw < 2.4:
            if rk != "flat":
                pitch = math.radians(12)
                roof_h = d / 2 * math.tan(pitch)
                hw = alt - 1.5 - roof_h
            if hw < 2.4:
                return None
    return w, d, hw, rk, pitch, over


def house_site(lay, central, w, d, over):
    """A house centre seen in the frame (central: well inside it, else also just outside it), aligned with a
    nearby road or the grid and pushed off the roads. Returns ((cx, cy, ang, world footprint), False), or
    (None, retry_smaller) when the site is unusable."""
    rng, cam, S = lay.rng, lay.cam, lay.S
    if central:
        u, v = rng.uniform(0.15, 0.85, 2) * S
    else:
        u, v = rng.uniform(-0.25, 1.25, 2) * S
    p = cam.backproject(u, v, 0.0)
    if p is None:
        return None, False
    cx, cy = p[0], p[1]
    ang = lay.grid + (pick(rng, [0, np.pi / 2]) if rng.random() < 0.85 else rng.uniform(0, np.pi)) + rng.normal(0, 0.03)
    for (px, py, a, tot, _) in lay.roads:
        if abs((cx - px) * -math.sin(a) + (cy - py) * math.cos(a)) < tot + 25 and rng.random() < 0.8:
            ang = a + pick(rng, [0, np.pi / 2]) + rng.normal(0, 0.02)
            break
    margin = rng.uniform(0.5, 2.5)
    cx, cy = push_off_roads(lay, cx, cy, ang, w / 2 + over + 0.6, d / 2 + over + 0.6, margin)
    uv_, _ = cam.project(np.array([[cx, cy, 0.0]]))
    if not (-0.8 * S < uv_[0, 0] < 1.8 * S and -0.8 * S < uv_[0, 1] < 1.8 * S):
        return None, True
    poly = rect_poly(cx, cy, ang, w / 2 + over + 0.6, d / 2 + over + 0.6)
    if not lay.sc.world_free(poly, margin):
        return None, True
    return (cx, cy, ang, poly), False


def build_house(lay, rk, cx, cy, ang, w, d, hw, pitch, over, owner):
    """Prims and label pieces of one house; a pitched one may get a roof decal, an L / T wing and a chimney.
    Returns (prims, pieces, inner, ztop, wing): inner = (ix, iy, z) of a flat roof's usable area (None for a
    pitched roof), ztop = the top of the walls or parapet (flat) or of the ridge, wing = the wing's world
    footprint or None."""
    sc, rng, kind = lay.sc, lay.rng, lay.kind
    if rk == "flat":
        prims, pieces, inner, ztop = build_flat_house(sc, rng, cx, cy, ang, w, d, hw, owner, kind)
        return prims, pieces, inner, ztop, None
    if kind == "rural" and w > 12 or kind == "industrial":
        roofmat = RoofMetal(rng)
    else:
        r = rng.random()
        roofmat = RoofTiles(rng) if r < 0.65 else (RoofMetal(rng) if r < 0.85 else RoofTiles(rng, "slate"))
    wall = Wall(rng, hw)
    prims, pieces, ztop, _ = build_pitched_house(sc, rng, cx, cy, ang, w, d, hw, owner, rk, pitch, over, roofmat, wall)
    if rng.random() < 0.25:
        add_roof_decal(rng, prims, roofmat)
    wing = None
    if rng.random() < 0.25 and w > 8:
        wing = add_house_wing(lay, prims, pieces, cx, cy, ang, w, d, hw, pitch, over, owner, roofmat, wall, ztop)
    if rng.random() < 0.35 and rk == "gable":
        add_chimney(lay, prims, pieces, cx, cy, ang, w, d, hw, pitch, owner)
    return prims, pieces, None, ztop, wing


def add_roof_decal(rng, prims, roofmat):
    """A solar panel or skylight decal on one sloped roof plane, if that plane is large enough."""
    rf = [f for f in prims if f.mat is roofmat and f.n[2] < 0.999]
    f = pick(rng, rf)
    du, dv = f.umax - f.umin, f.vmax - f.vmin
    if du > 4 and dv > 3:
        pu, pv = rng.uniform(0.3, 0.6) * du, rng.uniform(0.4, 0.7) * dv
        u0 = f.umin + rng.uniform(0.15 * du, du - pu - 0.15 * du) if du - pu > 0.3 * du else f.umin + 0.15 * du
        v0 = f.vmin + 0.2 * dv
        f.mat = Decaled(roofmat, [(u0, v0, u0 + pu, v0 + pv, Solar(rng) if rng.random() < 0.8 else Glass(rng))])


def add_house_wing(lay, prims, pieces, cx, cy, ang, w, d, hw, pitch, over, owner, roofmat, wall, ztop):
    """An L / T wing (a second gable-roofed box, lower than the main ridge) added to prims and pieces when
    its footprint is free; returns that footprint or None."""
    rng, sc = lay.rng, lay.sc
    ww = rng.uniform(0.45, 0.8) * d
    ext = rng.uniform(2.0, 6.0)
    wl = d / 2 + ext
    delta = rng.uniform(0.9, 2.5)
    sgnx, sgny = pick(rng, [1, -1]), pick(rng, [1, -1])
    lxc = sgnx * (w / 2 - ww / 2 - delta)
    lyc = sgny * wl / 2
    Wf, _, _ = frame(cx, cy, ang)
    wc = Wf(lxc, lyc, 0)
    wpitch = pitch
    wprims, wpieces, wz, _ = build_pitched_house(sc, rng, wc[0], wc[1], ang + np.pi / 2, wl, ww, hw * rng.uniform(0.8, 1.0),
                                                 owner, "gable", wpitch, over, roofmat, wall)
    wpoly = rect_poly(wc[0], wc[1], ang + np.pi / 2, wl / 2 + over + 0.6, ww / 2 + over + 0.6)
    if wz < ztop and sc.world_free(wpoly, 0.8):
        prims += wprims
        pieces += wpieces
        return wpoly
    return None


def add_chimney(lay, prims, pieces, cx, cy, ang, w, d, hw, pitch, owner):
    """A chimney on a gable roof, kept only if it projects inside the house's silhouette."""
    rng, sc = lay.rng, lay.sc
    chx, chy = rng.uniform(-0.35, 0.35) * w, rng.uniform(-0.25, 0.25) * d
    Wf, _, _ = frame(cx, cy, ang)
    cp = Wf(chx, chy, 0)
    zroof = hw + (d / 2 - abs(chy)) * math.tan(pitch)
    cm = Plain(rng, pick(rng, BRICK + [(0.6, 0.6, 0.58)]), 0.05)
    chz = min(zroof + rng.uniform(0.5, 1.1), lay.alt - 1.2)
    cf, cv = box(cp[0], cp[1], ang, rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.4), hw, chz, cm, cm, owner)
    hh = sc.img_hull(np.concatenate(pieces))
    ch_uv, _ = lay.cam.project(cv)
    if hh is not None and all(_signed_dists(p2, hh).min() > 0.5 for p2 in ch_uv):
        prims += cf


def roof_item_kind(rng, ix, iy):
    """Size (hx, hy, hz) and top and side materials of a random flat-roof item (AC unit, vent, skylight,
    stair housing, solar row, pipe); None for a stair housing on a small roof."""
    t = pick(rng, ["ac", "ac", "vent", "vent", "sky", "house", "solar", "pipe"])
    if t == "ac":
        hx_, hy_, hz = rng.uniform(0.4, 0.8), rng.uniform(0.3, 0.6), rng.uniform(0.4, 1.0)
        top = ACTop(rng, hx_, hy_)
        sidem = Plain(rng, jit(rng, (0.72, 0.72, 0.70), 0.04), 0.04)
    elif t == "vent":
        hx_ = hy_ = rng.uniform(0.1, 0.3)
        hz = rng.uniform(0.2, 0.7)
        top = sidem = Plain(rng, pick(rng, [(0.6, 0.6, 0.62), (0.3, 0.3, 0.3), (0.75, 0.75, 0.72)]), 0.05, spec=0.2)
    elif t == "sky":
        hx_, hy_, hz = rng.uniform(0.4, 1.2), rng.uniform(0.4, 0.9), rng.uniform(0.15, 0.4)
        top = Glass(rng)
        sidem = Plain(rng, (0.6, 0.6, 0.6), 0.03)
    elif t == "house":
        if ix * iy < 40:
            return None
        hx_, hy_, hz = rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0), rng.uniform(2.0, 2.8)
        top = FlatRoof(rng, pick(rng, ["membrane", "bitumen", "gravel"]))
        sidem = Wall(rng, hz, "plaster")
        sidem.windows = False
    elif t == "solar":
        hx_, hy_, hz = rng.uniform(1.0, 3.0), rng.uniform(0.5, 0.9), 0.12
        top = Solar(rng)
        sidem = Plain(rng, (0.5, 0.5, 0.5), 0.03)
    else:
        hx_, hy_, hz = rng.uniform(1.5, 4.0), rng.uniform(0.08, 0.15), rng.uniform(0.15, 0.3)
        top = sidem = Plain(rng, pick(rng, [(0.65, 0.65, 0.66), (0.5, 0.5, 0.52)]), 0.04, spec=0.2)
    return hx_, hy_, hz, top, sidem


def add_roof_items(lay, cx, cy, ang, ix, iy, zr, owner, hull, prims, items):
    """Roof items on a flat roof, clear of each other, of the nest and of the parapet's shadow band, and
    projecting inside the house's image hull (so part of the House label)."""
    rng = lay.rng
    nitem = int(rng.integers(0, 9)) if ix * iy > 6 else int(rng.integers(0, 2))
    for _ in range(nitem):
        spec = roof_item_kind(rng, ix, iy)
        if spec is None:
            continue
        hx_, hy_, hz, top, sidem = spec
        if zr + hz > lay.alt - 1.0:
            continue
        m = hz * 0.95 + 0.3
        if hx_ + m >= ix or hy_ + m >= iy:
            continue
        ok = False
        for _ in range(8):
            lx, ly = rng.uniform(-(ix - m - hx_), ix - m - hx_), rng.uniform(-(iy - m - hy_), iy - m - hy_)
            if all(abs(lx - a) > hx_ + b + 0.2 + (0.95 * hz + 0.3) * nst or abs(ly - c) > hy_ + e + 0.2 + (0.95 * hz + 0.3) * nst
                   for (a, c, b, e, nst) in items):
                ok = True
                break
        if not ok:
            continue
        Wf, _, _ = frame(cx, cy, ang)
        pnt = Wf(lx, ly, 0)
        f, iv = box(pnt[0], pnt[1], ang, hx_, hy_, zr, zr + hz, top, sidem, owner, top_frame=isinstance(top, ACTop))
        uvi, _ = lay.cam.project(iv)
        if all(_signed_dists(p2, hull).min() > 0.5 for p2 in uvi):
            prims += f
            items.append((lx, ly, hx_, hy_, False))


def add_driveway(lay, cx, cy, w):
    """In suburbs and towns, perhaps a driveway from the house at (cx, cy) to the first road."""
    rng = lay.rng
    if not (lay.roads and lay.kind in ("suburb", "urban") and rng.random() < 0.6):
        return
    px, py, a, tot, _ = lay.roads[0]
    nx, ny = -math.sin(a), math.cos(a)
    dd = (cx - px) * nx + (cy - py) * ny
    if tot < abs(dd) < tot + 14:
        L2 = abs(dd) - tot
        sgn = 1 if dd > 0 else -1
        along = (cx - px) * math.cos(a) + (cy - py) * math.sin(a) + rng.uniform(-0.3, 0.3) * w
        mx = px + math.cos(a) * along + nx * sgn * (tot + L2 / 2)
        my = py + math.sin(a) * along + ny * sgn * (tot + L2 / 2)
        dm = pick(rng, [Concrete(rng, None, 3.0), Pavers(rng), Gravel(rng), Asphalt(rng)])
        dw = rng.uniform(1.3, 2.0)
        lay.g.layers.insert(0, Layer("rect", mx, my, a, dw, L2 / 2, dm))
        if L2 > 5.5:
            lay.drives.append((mx, my, a, L2))


# ---------------------------------------------------------------------------- hard negatives, cars, fences, trees
def commit_obstacle(sc, prims, poly, hull, ao=None):
    """Add an unlabelled object: its prims, world footprint, image hull and (optionally) ground AO box."""
    sc.prims += prims
    sc.obst.append(poly)
    sc.all_hulls.append(hull)
    if ao is not None:
        sc.ao.append(ao)


def place_hard_negatives(lay):
    """Sometimes 1-2 hard negatives (never labelled): containers, cabinets, chests, vans, painted pads,
    tarps, empty pads."""
    rng = lay.rng
    if rng.random() >= 0.45:
        return
    for _ in range(int(rng.integers(1, 3))):
        t = pick(rng, ["container", "cabinet", "chest", "pad", "pad", "tarp", "van", "emptypad"])
        for _try in range(12):
            if try_hard_negative(lay, t):
                break


def try_hard_negative(lay, t):
    """One placement attempt of a hard negative of type t; returns whether it was placed."""
    rng, sc, alt = lay.rng, lay.sc, lay.alt
    u, v = rng.uniform(0.05, 0.95, 2) * lay.S
    p = lay.cam.backproject(u, v, 0.0)
    ang = lay.grid + rng.normal(0, 0.3)
    if t == "container":
        hx, hy, hz = pick(rng, [3.03, 6.1]), 1.22, 2.59
    elif t == "cabinet":
        hx, hy, hz = rng.uniform(0.25, 0.6), rng.uniform(0.15, 0.3), rng.uniform(1.1, 1.9)
    elif t == "chest":
        hx, hy, hz = rng.uniform(0.2, 0.35), rng.uniform(0.15, 0.25), rng.uniform(0.3, 0.5)
    elif t == "van":
        hx, hy, hz = rng.uniform(2.4, 3.0), rng.uniform(0.95, 1.05), rng.uniform(1.9, 2.4)
    else:
        hx = hy = rng.uniform(1.0, 4.0)
        hz = 0.0
    if hz > alt - 2.0:
        return False
    poly = rect_poly(p[0], p[1], ang, hx + 0.3, hy + 0.3)
    if not sc.world_free(poly, 0.5):
        return False
    if t in ("pad", "emptypad", "tarp"):
        if t == "pad":
            m = Markings(rng, hx)
        elif t == "tarp":
            m = Tarp(rng)
        else:
            m = Concrete(rng, None, rng.uniform(1, 2))
        lay.g.layers.append(Layer("rect", p[0], p[1], ang, hx, hy, m, rough=0.05 if t == "tarp" else 0, seed=lay.seedi()))
        sc.obst.append(poly)
        return True
    white = (rng.uniform(0.82, 0.93),) * 3
    if t == "container":
        col = white if rng.random() < 0.6 else pick(rng, [(0.2, 0.35, 0.6), (0.6, 0.15, 0.1), (0.2, 0.45, 0.3),
                                                          (0.8, 0.45, 0.1)])
        top = Corrugated(rng, col, 0.3, 0)
        side = Corrugated(rng, col, 0.28, 0)
        f, vv = box(p[0], p[1], ang, hx, hy, 0, hz, top, side, 0)
    elif t == "van":
        f, vv = car_prims(rng, p[0], p[1], ang, hx, hy, hz, white)
    else:
        top = Plain(rng, white, 0.04)
        side = NestSide(rng, white) if t == "cabinet" else Plain(rng, white, 0.04)
        f, vv = box(p[0], p[1], ang, hx, hy, 0, hz, top, side, 0, chamfer=0.01 if t == "chest" else 0)
    hull = sc.img_hull(vv)
    if hull is None or not sc.img_free(hull, True, 3.0):
        return False
    commit_obstacle(sc, f, poly, hull, (p[0], p[1], ang, hx, hy, 0.3, 0.4))
    return True


def place_cars(lay):
    """Cars on the roads, on the driveways or (industrial and urban lots) anywhere on hard ground."""
    rng, kind = lay.rng, lay.kind
    ncar = int(rng.integers(0, 5)) if kind in ("suburb", "urban", "industrial") else int(rng.integers(0, 2))
    for _ in range(ncar):
        for _try in range(8):
            if try_car(lay):
                break


def car_site(lay):
    """(cx, cy, ang, ignore_roads) of a car candidate, or None where this scene has no place for it."""
    rng, roads, drives = lay.rng, lay.roads, lay.drives
    if roads and rng.random() < 0.6:
        px, py, a, tot, rd = roads[int(rng.integers(len(roads)))]
        along = rng.uniform(-1.2, 1.2) * lay.R0
        lane = rng.uniform(0.3, 0.7) * rd.hw * pick(rng, [1, -1])
        cx = px + math.cos(a) * along - math.sin(a) * lane
        cy = py + math.sin(a) * along + math.cos(a) * lane
        ang = a + pick(rng, [0, np.pi]) + rng.normal(0, 0.02)
        return cx, cy, ang, True
    if drives and rng.random() < 0.7:
        mx, my, a, L2 = drives[int(rng.integers(len(drives)))]
        off = rng.uniform(-0.5, 0.5) * (L2 - 5.0)
        cx, cy = mx - math.sin(a) * off, my + math.cos(a) * off
        ang = a + np.pi / 2 + pick(rng, [0, np.pi]) + rng.normal(0, 0.03)
        return cx, cy, ang, False
    if lay.kind in ("industrial", "urban") and not isinstance(lay.base, (Grass, Field)):
        u, v = rng.uniform(0, 1, 2) * lay.S
        p = lay.cam.backproject(u, v, 0.0)
        cx, cy = p[0], p[1]
        ang = lay.grid + pick(rng, [0, np.pi / 2, np.pi]) + rng.normal(0, 0.1)
        return cx, cy, ang, False
    return None


def try_car(lay):
    """One placement attempt of a car; True when placed or when cars are too tall for this camera."""
    rng, sc = lay.rng, lay.sc
    site = car_site(lay)
    if site is None:
        return False
    cx, cy, ang, ignore_roads = site
    hx, hy, hz = rng.uniform(2.0, 2.45), rng.uniform(0.86, 0.95), rng.uniform(1.35, 1.6)
    if hz > lay.alt - 2.5:
        return True
    poly = rect_poly(cx, cy, ang, hx + 0.3, hy + 0.3)
    obst = [o for o in sc.obst if not (ignore_roads and len(o) == 4 and np.ptp(o[:, 0]) + np.ptp(o[:, 1]) > 300)]
    if not all(convex_gap(poly, o) > 0.3 for o in obst):
        return False
    f, vv = car_prims(rng, cx, cy, ang, hx, hy, hz, pick(rng, CARS))
    hull = sc.img_hull(vv)
    if hull is None or not sc.img_free(hull, True, 3.0):
        return False
    commit_obstacle(sc, f, poly, hull, (cx, cy, ang, hx, hy, 0.35, 0.55))
    return True


def place_fences(lay):
    """Hedges, fences and low walls along the grid directions."""
    rng, sc, kind = lay.rng, lay.sc, lay.kind
    nf = int(rng.integers(0, 4)) if kind in ("suburb", "rural", "urban") else int(rng.integers(0, 2))
    for _ in range(nf):
        for _try in range(6):
            u, v = rng.uniform(-0.1, 1.1, 2) * lay.S
            p = lay.cam.backproject(u, v, 0.0)
            ang = lay.grid + pick(rng, [0, np.pi / 2]) + rng.normal(0, 0.02)
            ln = rng.uniform(4, 25)
            t = pick(rng, ["hedge", "fence", "wall"])
            if t == "hedge":
                th, hz, m = rng.uniform(0.3, 0.6), rng.uniform(0.8, 1.8), Foliage(rng)
            elif t == "fence":
                th, hz = rng.uniform(0.02, 0.05), rng.uniform(1.0, 1.8)
                m = Plain(rng, pick(rng, [(0.45, 0.33, 0.22), (0.35, 0.36, 0.33), (0.55, 0.45, 0.35)]), 0.1, 0.3)
            else:
                th, hz = rng.uniform(0.15, 0.3), rng.uniform(0.5, 1.2)
                m = Concrete(rng, None, 1.5) if rng.random() < 0.5 else Plain(rng, pick(rng, BRICK), 0.06)
            if hz > lay.alt - 2.0:
                break
            poly = rect_poly(p[0], p[1], ang, ln / 2, th / 2 + 0.2)
            if not sc.world_free(poly, 0.4):
                continue
            f, vv = box(p[0], p[1], ang, ln / 2, th / 2, 0, hz, m, m, 0)
            hull = sc.img_hull(vv)
            if hull is None or not sc.img_free(hull, True, 3.0):
                continue
            commit_obstacle(sc, f, poly, hull, (p[0], p[1], ang, ln / 2, th / 2, 0.25, 0.35))
            break


def place_trees(lay):
    """Trees and shrubs: clusters of ellipsoid canopies (no AO box)."""
    rng, sc, alt = lay.rng, lay.sc, lay.alt
    ntree = {"suburb": (2, 13), "rural": (0, 10), "industrial": (0, 4), "urban": (1, 9), "open": (0, 8)}[lay.kind]
    ntree = int(rng.integers(*ntree))
    for _ in range(ntree):
        for _try in range(6):
            shrub = rng.random() < 0.3
            r = rng.uniform(0.4, 1.2) if shrub else rng.uniform(1.5, 4.5)
            top = r * rng.uniform(1.1, 1.6) if shrub else rng.uniform(max(4.0, 1.8 * r), max(5.0, 3.5 * r))
            if top > alt - 2.0:
                r *= 0.5
                top = min(top, alt - 2.0)
                if top < 0.5 or r < 0.3:
                    break
            u, v = rng.uniform(-0.1, 1.1, 2) * lay.S
            p = lay.cam.backproject(u, v, 0.0)
            poly = rect_poly(p[0], p[1], 0, r * 0.7, r * 0.7)
            if not sc.world_free(poly, 0.2):
                continue
            rz = r * rng.uniform(0.6, 0.9)
            cz = top - rz
            mat = Foliage(rng)
            sph = [Ellip((p[0], p[1], cz), (r, r, rz), mat)]
            for _k in range(int(rng.integers(1, 5))):
                a = rng.uniform(0, 2 * np.pi)
                dd = rng.uniform(0.3, 0.6) * r
                rr = r * rng.uniform(0.45, 0.7)
                sph.append(Ellip((p[0] + dd * math.cos(a), p[1] + dd * math.sin(a), cz - rng.uniform(0, 0.4) * rz),
                                 (rr, rr, rr * rng.uniform(0.7, 0.95)), mat))
            vv = np.concatenate([[s.c + np.array([sx, sy, sz]) * s.r for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
                                 for s in sph])
            hull = sc.img_hull(vv)
            if hull is None or not sc.img_free(hull, True, 3.0):
                continue
            commit_obstacle(sc, sph, poly, hull)
            break


def car_prims(rng, cx, cy, ang, hx, hy, hz, col):
    paint = CarPaint(rng, col)
    glass = Glass(rng, (0.06, 0.07, 0.08))
    z0 = 0.18
    zb = z0 + (hz - z0) * 0.5
    f1, v1 = box(cx, cy, ang, hx, hy, z0, zb, paint, paint, 0, chamfer=0.06)
    W, ex, ey = frame(cx, cy, ang)
    cs = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    off = rng.uniform(-0.2, 0.1) * hx
    bx, by = hx * 0.55, hy * 0.92
    tx, ty = hx * 0.38, hy * 0.78
    Bc = [W(off + sx * bx, sy * by, zb) for sx, sy in cs]
    Tc = [W(off + sx * tx, sy * ty, hz) for sx, sy in cs]
    faces = [Face(Tc, paint, 0, hint=(0, 0, 1))]
    outs = [ey, -ex, -ey, ex]
    for k in range(4):
        k2 = (k + 1) % 4
        faces.append(Face([Bc[k], Bc[k2], Tc[k2], Tc[k]], glass, 0, hint=outs[k] + np.array([0, 0, 0.5])))
    return f1 + faces, np.concatenate([v1, np.array(Bc + Tc)])


# ============================================================================ renderer
def raster_face(cam, f, k, zbuf, fid, cov):
    pc = cam.to_cam(f.verts)
    z = pc[:, 2]
    if z.max() <= NEAR:
        return
    if not f.two_sided and float(f.n @ (cam.C - f.verts[0])) <= 0:
        return
    if z.min() <= NEAR:
        out = []
        n = len(pc)
        for i in range(n):
            a, b = pc[i - 1], pc[i]
            ain, bin_ = a[2] > NEAR, b[2] > NEAR
            if ain != bin_:
                t = (NEAR - a[2]) / (b[2] - a[2])
                out.append(a + t * (b - a))
            if bin_:
                out.append(b)
        pc = np.array(out)
    xs = cam.f * pc[:, 0] / pc[:, 2] + cam.cx
    ys = cam.f * pc[:, 1] / pc[:, 2] + cam.cy
    x0, x1 = max(int(math.floor(xs.min())), 0), min(int(math.ceil(xs.max())) + 1, cam.W)
    y0, y1 = max(int(math.floor(ys.min())), 0), min(int(math.ceil(ys.max())) + 1, cam.H)
    if x0 >= x1 or y0 >= y1:
        return
    sl = (slice(y0, y1), slice(x0, x1))
    Dx, Dy, Dz = cam.Dx[sl], cam.Dy[sl], cam.Dz[sl]
    n = f.n
    nD = n[0] * Dx + n[1] * Dy + n[2] * Dz
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (f.d - float(n @ cam.C)) / nD
    CO = cam.C - f.O
    u = float(f.e1 @ CO) + t * (f.e1[0] * Dx + f.e1[1] * Dy + f.e1[2] * Dz)
    v = float(f.e2 @ CO) + t * (f.e2[0] * Dx + f.e2[1] * Dy + f.e2[2] * Dz)
    m = np.isfinite(t) & (t > NEAR)
    for (ax, ay, ex, ey) in f.edges:
        m &= (ex * (v - ay) - ey * (u - ax)) >= -1e-9
    if cov is not None and f.owner in cov:
        cov[f.owner][sl] |= m
    zb = zbuf[sl]
    w = m & (t < zb)
    zb[w] = t[w]
    fid[sl][w] = k


def raster_ellip(cam, e, k, zbuf, fid):
    corners = np.array([e.c + np.array([sx, sy, sz]) * e.r for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    uv, z = cam.project(corners)
    if (z <= NEAR).any():
        return
    x0, x1 = max(int(math.floor(uv[:, 0].min())), 0), min(int(math.ceil(uv[:, 0].max())) + 1, cam.W)
    y0, y1 = max(int(math.floor(uv[:, 1].min())), 0), min(int(math.ceil(uv[:, 1].max())) + 1, cam.H)
    if x0 >= x1 or y0 >= y1:
        return
    sl = (slice(y0, y1), slice(x0, x1))
    q = (cam.C - e.c) / e.r
    dx, dy, dz = cam.Dx[sl] / e.r[0], cam.Dy[sl] / e.r[1], cam.Dz[sl] / e.r[2]
    a = dx * dx + dy * dy + dz * dz
    b = 2 * (q[0] * dx + q[1] * dy + q[2] * dz)
    c = float(q @ q) - 1
    disc = b * b - 4 * a * c
    m = disc > 0
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    m &= t > NEAR
    if e.ragged and m.any():
        ii = np.nonzero(m)
        tt = t[ii]
        P = cam.C[None, :] + tt[:, None] * np.stack([cam.Dx[sl][ii], cam.Dy[sl][ii], cam.Dz[sl][ii]], 1)
        nn = (P - e.c) / (e.r ** 2)
        nn /= np.linalg.norm(nn, axis=1, keepdims=True)
        Dd = np.stack([cam.Dx[sl][ii], cam.Dy[sl][ii], cam.Dz[sl][ii]], 1)
        Dd /= np.linalg.norm(Dd, axis=1, keepdims=True)
        cosv = -np.sum(nn * Dd, 1)
        fp = (tt * cam.Dn[sl][ii] / cam.f).astype(np.float32)
        nz = fbm(P[:, 0].astype(np.float32) + P[:, 2].astype(np.float32), P[:, 1].astype(np.float32) - P[:, 2].astype(np.float32),
                 0.35, fp, 2, 77) * 0.5 + 0.5
        cut = smooth(0.55, 1.0, 1 - cosv)
        keep = nz > cut * 0.95
        mm = np.zeros_like(m)
        mm[ii] = keep
        m = mm
    zb = zbuf[sl]
    w = m & (t < zb)
    zb[w] = t[w]
    fid[sl][w] = k


def shadow_lit(sc, P, nrm, need):
    """Sun visibility in [0, 1] for points P (N,3) with normals nrm, from an orthographic shadow map."""
    s = sc.light.s
    w = s
    a = np.cross(w, [0, 0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.array([1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(w, a)
    out = np.ones(len(P), np.float32)
    sel = np.nonzero(need)[0]
    if len(sel) == 0:
        return out
    Ps = P[sel]
    A, B, Lm = Ps @ a, Ps @ b, Ps @ w
    A0, A1, B0, B1 = A.min(), A.max(), B.min(), B.max()
    ts = max(max(A1 - A0, B1 - B0) / 1200.0, 0.003)
    A0 -= 3 * ts
    B0 -= 3 * ts
    nx = int((A1 - A0) / ts) + 6
    ny = int((B1 - B0) / ts) + 6
    smap = np.full((ny, nx), -np.inf, np.float32)
    for p in sc.prims:
        if not p.cast:
            continue
        if isinstance(p, Face):
            nw = float(p.n @ w)
            if abs(nw) < 1e-4:
                continue
            Va, Vb = (p.verts @ a - A0) / ts - 0.5, (p.verts @ b - B0) / ts - 0.5
            i0, i1 = max(int(math.floor(Va.min())), 0), min(int(math.ceil(Va.max())) + 1, nx)
            j0, j1 = max(int(math.floor(Vb.min())), 0), min(int(math.ceil(Vb.max())) + 1, ny)
            if i0 >= i1 or j0 >= j1:
                continue
            ii = np.arange(i0, i1)[None, :].astype(np.float64)
            jj = np.arange(j0, j1)[:, None].astype(np.float64)
            pol = np.stack([Va, Vb], 1)
            if poly_area(pol) < 0:
                pol = pol[::-1]
            m = np.ones((j1 - j0, i1 - i0), bool)
            for k in range(len(pol)):
                ax_, ay_ = pol[k]
                ex_, ey_ = pol[(k + 1) % len(pol)] - pol[k]
                m &= (ex_ * (jj - ay_) - ey_ * (ii - ax_)) >= -1e-9
            if not m.any():
                continue
            al = A0 + (ii + 0.5) * ts
            be = B0 + (jj + 0.5) * ts
            lam = (p.d - al * float(p.n @ a) - be * float(p.n @ b)) / nw
            sub = smap[j0:j1, i0:i1]
            np.maximum(sub, np.where(m, lam, -np.inf).astype(np.float32), out=sub)
        else:
            cb = np.array([p.c + np.array([sx, sy, sz]) * p.r for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            Va, Vb = (cb @ a - A0) / ts - 0.5, (cb @ b - B0) / ts - 0.5
            i0, i1 = max(int(math.floor(Va.min())), 0), min(int(math.ceil(Va.max())) + 1, nx)
            j0, j1 = max(int(math.floor(Vb.min())), 0), min(int(math.ceil(Vb.max())) + 1, ny)
            if i0 >= i1 or j0 >= j1:
                continue
            al = A0 + (np.arange(i0, i1)[None, :] + 0.5) * ts
            be = B0 + (np.arange(j0, j1)[:, None] + 0.5) * ts
            Ox = (al * a[0] + be * b[0] - p.c[0]) / p.r[0]
            Oy = (al * a[1] + be * b[1] - p.c[1]) / p.r[1]
            Oz = (al * a[2] + be * b[2] - p.c[2]) / p.r[2]
            d = w / p.r
            qa = float(d @ d)
            qb = 2 * (Ox * d[0] + Oy * d[1] + Oz * d[2])
            qc = Ox * Ox + Oy * Oy + Oz * Oz - 1
            disc = qb * qb - 4 * qa * qc
            lam = np.where(disc > 0, (-qb + np.sqrt(np.maximum(disc, 0))) / (2 * qa), -np.inf)
            sub = smap[j0:j1, i0:i1]
            np.maximum(sub, lam.astype(np.float32), out=sub)
    sm = smap.ravel()
    fx = ((A - A0) / ts - 0.5).astype(np.float32)
    fy = ((B - B0) / ts - 0.5).astype(np.float32)
    ix = np.clip(np.floor(fx).astype(np.int32), 0, nx - 2)
    iy = np.clip(np.floor(fy).astype(np.int32), 0, ny - 2)
    wx = np.clip(fx - ix, 0, 1)
    wy = np.clip(fy - iy, 0, 1)
    cth = np.clip(nrm[sel] @ w.astype(np.float32), 0.05, 1.0)
    tanth = np.sqrt(1 - cth * cth) / cth
    thr = (Lm + ts * (1.2 + 1.5 * np.minimum(tanth, 8)) + 0.01).astype(np.float32)
    k = iy * nx + ix
    occ = ((sm[k] > thr) * (1 - wx) * (1 - wy) + (sm[k + 1] > thr) * wx * (1 - wy)
           + (sm[k + nx] > thr) * (1 - wx) * wy + (sm[k + nx + 1] > thr) * wx * wy)
    out[sel] = 1 - occ
    return out


def render(sc, rng, check=False):
    """Returns (sRGB uint8 image, owner buffer (H,W) int, coverage dict or None, QR module hits)."""
    cam = sc.cam
    H, W = cam.H, cam.W
    zbuf, fid, cov = raster_prims(sc, check)
    flat = fid.ravel()
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat + 1, minlength=len(sc.prims) + 1)
    starts = np.concatenate([[0], np.cumsum(counts)])
    tz = zbuf.ravel().copy()
    owner_of = np.array([p.owner for p in sc.prims] + [-1], np.int64)
    owner_buf = owner_of[flat].reshape(H, W)
    alb, nrm, spec, qr_hits = shade_prims(sc, tz, order, starts)
    aob = shade_ground(sc, tz, alb, order[starts[0]:starts[1]])
    rad = light_pixels(sc, tz, alb, nrm, spec, aob)
    img = rad.reshape(H, W, 3)
    return post(img, rng, sc), owner_buf, cov, qr_hits


def raster_prims(sc, check):
    """z-buffer, prim index buffer (-1: ground) and, with check, each labelled owner's coverage mask."""
    cam = sc.cam
    H, W = cam.H, cam.W
    zbuf = np.full((H, W), np.inf)
    fid = np.full((H, W), -1, np.int32)
    cov = None
    if check:
        cov = {inst["owner"]: np.zeros((H, W), bool) for inst in sc.instances if inst["cat"] != CAT_QR}
    for k, p in enumerate(sc.prims):
        if isinstance(p, Face):
            raster_face(cam, p, k, zbuf, fid, cov)
        else:
            raster_ellip(cam, p, k, zbuf, fid)
    return zbuf, fid, cov


def shade_prims(sc, tz, order, starts):
    """Albedo, normal and specular weight of the pixels that see a prim (order/starts: the pixels grouped by
    prim index), and the QR module hits [(QR owner, pixel indices)]."""
    cam = sc.cam
    N = cam.H * cam.W
    rays = (cam.Dx.ravel(), cam.Dy.ravel(), cam.Dz.ravel(), cam.Dn.ravel())
    Dx, Dy, Dz, Dn = rays
    alb = np.zeros((N, 3), np.float32)
    nrm = np.zeros((N, 3), np.float32)
    nrm[:, 2] = 1
    spec = np.zeros(N, np.float32)
    qr_hits = []
    for k, p in enumerate(sc.prims):
        idx = order[starts[k + 1]:starts[k + 2]]
        if len(idx) == 0:
            continue
        t = tz[idx]
        D = np.stack([Dx[idx], Dy[idx], Dz[idx]], 1)
        P = cam.C[None, :] + t[:, None] * D
        if isinstance(p, Face):
            col, sp, nn = shade_face(cam, p, idx, t, D, P, rays, qr_hits)
        else:
            nn = (P - p.c) / (p.r ** 2)
            nn /= np.linalg.norm(nn, axis=1, keepdims=True)
            fp = (t * Dn[idx] / cam.f).astype(np.float32)
            col, sp, nn = p.mat.sphere(P, nn, fp)
        nrm[idx] = nn
        alb[idx] = col
        spec[idx] = sp
    return alb, nrm, spec, qr_hits


def shade_face(cam, p, idx, t, D, P, rays, qr_hits):
    """Material colour, specular weight and camera-facing normal of face p at the pixels idx (ray lengths t,
    directions D, points P); appends the face's QR module hits to qr_hits."""
    Dx, Dy, Dz, Dn = rays
    R = cam.R
    n = p.n
    cosi = np.abs(D @ n) / Dn[idx]
    fp = (t * Dn[idx] / cam.f / np.maximum(cosi, 0.25)).astype(np.float32)
    uv = (P - p.O) @ np.stack([p.e1, p.e2], 1)

    def sub(ox, oy, ii):
        """(u, v) on the face of the rays through the sub-pixel offsets (ox, oy) of the pixels idx[ii]."""
        j = idx[ii]
        Dd = np.stack([Dx[j], Dy[j], Dz[j]], 1) + (R[0][None, :] * ox + R[1][None, :] * oy) / cam.f
        tt = (p.d - float(p.n @ cam.C)) / (Dd @ p.n)
        PP = cam.C[None, :] + tt[:, None] * Dd
        u2 = (PP - p.O) @ p.e1
        v2 = (PP - p.O) @ p.e2
        return u2.astype(np.float32), v2.astype(np.float32)
    hits = []
    q = Q(uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32), fp, p, sub, hits)
    col, sp = p.mat(q)
    nn = n if (not p.two_sided or float(n @ (cam.C - p.verts[0])) > 0) else -n
    for (qo, hm) in hits:
        qr_hits.append((qo, idx[hm]))
    return col, sp, nn


def shade_ground(sc, tz, alb, gidx):
    """Ground albedo and the ground's ambient occlusion near objects at the pixels gidx (which see no prim);
    sets their ray lengths in tz. Returns the per-pixel AO factor (1 off the ground)."""
    cam = sc.cam
    N = cam.H * cam.W
    Dx, Dy, Dz, Dn = cam.Dx.ravel(), cam.Dy.ravel(), cam.Dz.ravel(), cam.Dn.ravel()
    aob = np.ones(N, np.float32)
    if len(gidx) == 0:
        return aob
    t = -cam.C[2] / Dz[gidx]
    tz[gidx] = t
    X = (cam.C[0] + t * Dx[gidx]).astype(np.float32)
    Y = (cam.C[1] + t * Dy[gidx]).astype(np.float32)
    fp = (t * Dn[gidx] / cam.f / np.maximum(np.abs(Dz[gidx]) / Dn[gidx], 0.25)).astype(np.float32)
    alb[gidx] = sc.ground.shade(X, Y, fp)
    ao = np.ones(len(gidx), np.float32)
    for (cx, cy, ang, hx, hy, rad, st) in sc.ao:
        R_ = math.hypot(hx, hy) + 4 * rad
        sel = np.nonzero((np.abs(X - cx) < R_) & (np.abs(Y - cy) < R_))[0]
        if len(sel) == 0:
            continue
        c, s = math.cos(ang), math.sin(ang)
        dx, dy = X[sel] - cx, Y[sel] - cy
        lx, ly = np.abs(dx * c + dy * s) - hx, np.abs(-dx * s + dy * c) - hy
        dist = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
        ao[sel] *= 1 - st * np.exp(-dist / rad)
    aob[gidx] = ao
    return aob


def light_pixels(sc, tz, alb, nrm, spec, aob):
    """Linear radiance (N, 3): sky (with AO) and shadowed Lambert sun light, a sky sheen and sun glints."""
    cam = sc.cam
    N = cam.H * cam.W
    Dx, Dy, Dz, Dn = cam.Dx.ravel(), cam.Dy.ravel(), cam.Dz.ravel(), cam.Dn.ravel()
    L = sc.light
    Pall = cam.C[None, :] + tz[:, None] * np.stack([Dx, Dy, Dz], 1)
    ndl = np.clip(nrm @ L.s.astype(np.float32), 0, None)
    if L.sun.max() > 0.02:
        lit = shadow_lit(sc, Pall, nrm, ndl > 0)
    else:
        lit = np.ones(N, np.float32)
    sky = L.sky.astype(np.float32)[None, :] * ((0.6 + 0.4 * nrm[:, 2]) * aob)[:, None]
    sun = L.sun.astype(np.float32)[None, :] * (ndl * lit)[:, None]
    rad = alb * (sky + sun)
    rad += spec[:, None] * (L.sky.astype(np.float32)[None, :] * 0.12)
    gl = np.nonzero((spec > 0.1) & (ndl > 0))[0]
    if len(gl):       # sun glints (Blinn-Phong) on shiny surfaces
        vdir = -np.stack([Dx[gl], Dy[gl], Dz[gl]], 1) / Dn[gl, None]
        hv = vdir + L.s[None, :]
        hv /= np.linalg.norm(hv, axis=1, keepdims=True)
        nh = np.clip(np.sum(nrm[gl] * hv, 1), 0, 1)
        rad[gl] += (spec[gl] * lit[gl] * nh ** 60 * 2.5)[:, None] * L.sun.astype(np.float32)[None, :]
    return rad


def gauss_blur(img, sigma):
    if sigma < 0.2:
        return img
    r = max(1, int(math.ceil(3 * sigma)))
    x = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    out = np.zeros_like(img)
    pad = np.pad(img, ((r, r), (0, 0), (0, 0)), mode="edge")
    for i, kv in enumerate(k):
        out += kv * pad[i:i + img.shape[0]]
    pad = np.pad(out, ((0, 0), (r, r), (0, 0)), mode="edge")
    out2 = np.zeros_like(img)
    for i, kv in enumerate(k):
        out2 += kv * pad[:, i:i + img.shape[1]]
    return out2


def motion_blur(img, length, ang):
    n = max(2, int(round(length)))
    out = np.zeros_like(img)
    H, W = img.shape[:2]
    r = n
    pad = np.pad(img, ((r, r), (r, r), (0, 0)), mode="edge")
    for i in range(n):
        t = i / (n - 1) - 0.5
        dx, dy = int(round(t * length * math.cos(ang))), int(round(t * length * math.sin(ang)))
        out += pad[r + dy:r + dy + H, r + dx:r + dx + W]
    return out / n


def post(img, rng, sc):
    H, W = img.shape[:2]
    # haze
    if rng.random() < 0.35:
        h = rng.uniform(0.02, 0.12) * (0.5 + sc.alt / 40)
        hz = img.mean() * rng.uniform(1.2, 2.0) * np.array([0.95, 1.0, 1.08])
        img = (img * (1 - h) + hz * h).astype(np.float32)
    # auto white balance (in linear light): the camera estimates the illuminant (sun + sky on a horizontal
    # white card) with some error and corrects most of it (less in warm evening light)
    wp = sc.light.sky + sc.light.sun * max(float(sc.light.s[2]), 0.0)
    wp = wp / wp.mean()
    strength = rng.uniform(0.2, 0.55) if sc.light.kind == "evening" else rng.uniform(0.7, 1.0)
    gains = wp ** (-strength) * (1 + rng.normal(0, 0.03, 3))
    img = img * (gains / gains.mean()).astype(np.float32)
    # exposure (log-average key) and a soft-shoulder tone curve
    lum = 0.2126 * img[..., 0] + 0.7152 * img[..., 1] + 0.0722 * img[..., 2]
    key = math.exp(float(np.mean(np.log(lum + 1e-4))))
    a = rng.uniform(0.16, 0.28) * (0.85 if sc.light.kind == "evening" else 1.0)
    x = img * (a / key)
    Lw = rng.uniform(1.6, 3.0)
    x = (x * (1 + x / (Lw * Lw)) / (1 + x)).astype(np.float32)
    x = np.clip(x, 0, 1) ** (1 / 2.2)
    sat = rng.uniform(0.85, 1.15)
    gray = x.mean(2, keepdims=True)
    x = gray + (x - gray) * sat
    # vignetting
    v = rng.uniform(0, 0.3)
    if v > 0:
        yy, xx = np.mgrid[0:H, 0:W]
        r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / (0.5 * (W * W + H * H) / 2)
        x = x * (1 - v * 0.5 * r2).astype(np.float32)[..., None]
    # optics
    r = rng.random()
    if r < 0.08:
        x = motion_blur(x, rng.uniform(2, 5) * W / 640, rng.uniform(0, np.pi))
    elif r < 0.22:
        x = gauss_blur(x, rng.uniform(0.9, 1.6) * W / 640)
    else:
        x = gauss_blur(x, rng.uniform(0.35, 0.65) * W / 640)
    if rng.random() < 0.5:   # in-camera sharpening
        k = rng.uniform(0.3, 0.9)
        x = x + k * (x - gauss_blur(x, 1.0 * W / 640))
    # sensor noise
    sr = rng.uniform(0.003, 0.012)
    ss = rng.uniform(0.004, 0.018)
    g = rng.standard_normal((H, W, 1), dtype=np.float32)
    c = rng.standard_normal((H, W, 3), dtype=np.float32)
    x = x + (sr + ss * np.sqrt(np.clip(x, 0, 1))) * (0.8 * g + 0.45 * c)
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


# ============================================================================ labels
def instance_polys(sc, inst):
    cam = sc.cam
    hulls = []
    for piece in inst["pieces"]:
        pc = cam.to_cam(piece)
        z = pc[:, 2]
        if (z <= NEAR).all():
            continue
        if (z <= NEAR).any():
            front, back = pc[z > NEAR], pc[z <= NEAR]
            extra = []
            for fpt in front:
                for bpt in back:
                    t = (fpt[2] - NEAR) / (fpt[2] - bpt[2])
                    extra.append(fpt + t * (bpt - fpt))
            pc = np.concatenate([front, np.array(extra)])
        uv = np.stack([cam.f * pc[:, 0] / pc[:, 2] + cam.cx, cam.f * pc[:, 1] / pc[:, 2] + cam.cy], 1)
        h = hull2d(uv)
        if len(h) >= 3:
            hulls.append(h)
    U = union_convex(hulls)
    out = []
    for p in U:
        c = clip_rect(p, cam.W, cam.H)
        if len(c) >= 3 and abs(poly_area(c)) > 1e-6:
            out.append(np.round(c, 2))
    return out, hulls


def scene_labels(sc):
    """Annotations (dicts without ids) for the labelled instances visible in the frame."""
    anns = []
    W, H = sc.cam.W, sc.cam.H
    for inst in sc.instances:
        polys, hulls = instance_polys(sc, inst)
        if not polys:
            continue
        if inst["cat"] == CAT_QR:
            h = hulls[0] if hulls else None
            if h is None or len(h) < 3:
                continue
            side = np.hypot(*(np.roll(h, -1, 0) - h).T).min()
            if side < MIN_QR_SIDE:
                continue
        mask = raster_polys(polys, W, H)
        area = int(mask.sum())
        if area < MIN_AREA:
            continue
        allp = np.concatenate(polys)
        x0, y0 = allp.min(0)
        x1, y1 = allp.max(0)
        anns.append(dict(category_id=inst["cat"], segmentation=[[float(v) for v in p.ravel()] for p in polys],
                         bbox=[float(round(x0, 2)), float(round(y0, 2)), float(round(x1 - x0, 2)), float(round(y1 - y0, 2))],
                         area=area, iscrowd=0, _owner=inst["owner"], _mask=mask))
    return anns


def qr_coverage(sc, inst):
    """Pixels whose ray hits the lid plane inside the module square (the QR drawn before occluders)."""
    cam = sc.cam
    f, lid = inst["lid"], inst["lidmat"]
    uv, z = cam.project(inst["pieces"][0])
    out = np.zeros((cam.H, cam.W), bool)
    x0, x1 = max(int(uv[:, 0].min()) - 3, 0), min(int(uv[:, 0].max()) + 4, cam.W)
    y0, y1 = max(int(uv[:, 1].min()) - 3, 0), min(int(uv[:, 1].max()) + 4, cam.H)
    if x0 >= x1 or y0 >= y1:
        return out
    sl = (slice(y0, y1), slice(x0, x1))
    D = np.stack([cam.Dx[sl], cam.Dy[sl], cam.Dz[sl]], -1)
    t = (f.d - f.n @ cam.C) / (D @ f.n)
    P = cam.C + t[..., None] * D
    u = (P - f.O) @ f.e1
    v = (P - f.O) @ f.e2
    su, sv = lid.qr_local(u, v)
    hq = lid.qr["q"] / 2
    out[sl] = (np.abs(su) < hq) & (np.abs(sv) < hq)
    return out


# ============================================================================ driver
def render_one(seed, i, size, check=False):
    rng = np.random.default_rng([seed, i])
    sc = make_scene(rng, size)
    img, owner_buf, cov, qr_hits = render(sc, rng, check)
    anns = scene_labels(sc)
    extra = None
    if check:
        qrbuf = np.full(owner_buf.size, -1, np.int64)
        for (qo, idx) in qr_hits:
            qrbuf[idx] = qo
        extra = dict(owner=owner_buf, cov=cov, qr=qrbuf.reshape(owner_buf.shape), sc=sc)
    return img, anns, sc, extra


def iou(a, b):
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 1.0


def check_image(anns, extra, results):
    sc = extra["sc"]
    by_owner = {inst["owner"]: inst for inst in sc.instances}
    for a in anns:
        inst = by_owner[a["_owner"]]
        poly = a["_mask"]
        if inst["cat"] == CAT_QR:
            own = qr_coverage(sc, inst)
            drawn = extra["qr"] == inst["owner"]
        else:
            own = extra["cov"][inst["owner"]]
            drawn = extra["owner"] == inst["owner"]
        # the frame-clipped own silhouette
        io = iou(poly, own)
        occl = 1 - drawn.sum() / max(own.sum(), 1)
        idr = iou(poly, drawn) if occl < 0.005 else None
        results.append(dict(cat=inst["cat"], area=a["area"], iou_own=io, iou_drawn=idr, occl=float(occl),
                            outside=int((drawn & ~own).sum())))


def write_json_atomic(path, obj):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".annotations.", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, separators=(",", ":"))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


COLS = {CAT_NEST: (255, 150, 0), CAT_QR: (255, 0, 255), CAT_HOUSE: (0, 220, 255)}


def make_preview(out_dir, items, path, tile=320, cols=3):
    rows = int(math.ceil(len(items) / cols))
    legend_h = 26
    canvas = Image.new("RGB", (tile * cols, tile * rows + legend_h), (20, 20, 20))
    counts = {1: 0, 2: 0, 3: 0}
    for k, (fname, anns, size) in enumerate(items):
        im = Image.open(os.path.join(out_dir, "images", fname)).convert("RGB").resize((tile, tile), Image.BILINEAR)
        ov = Image.new("RGBA", (tile, tile), (0, 0, 0, 0))
        dr = ImageDraw.Draw(ov)
        s = tile / size
        order = sorted(anns, key=lambda a: -a["category_id"])      # houses, then QR codes, then nests
        for a in order:
            counts[a["category_id"]] += 1
            for p in a["segmentation"]:
                pts = [(p[i] * s, p[i + 1] * s) for i in range(0, len(p), 2)]
                dr.polygon(pts, fill=COLS[a["category_id"]] + (45,))
        im = Image.alpha_composite(im.convert("RGBA"), ov).convert("RGB")
        dr2 = ImageDraw.Draw(im)
        for a in sorted(anns, key=lambda a: (a["category_id"] != 3, a["category_id"] == 2)):  # QR outlines on top
            for p in a["segmentation"]:
                pts = [(p[i] * s, p[i + 1] * s) for i in range(0, len(p), 2)]
                dr2.line(pts + [pts[0]], fill=COLS[a["category_id"]], width=2 if a["category_id"] != 2 else 1)
        canvas.paste(im, ((k % cols) * tile, (k // cols) * tile))
    dr = ImageDraw.Draw(canvas)
    font = ImageFont.load_default()
    x = 8
    y = tile * rows + 7
    for cid, name in ((1, "Nest"), (2, "QRcode"), (3, "House")):
        dr.rectangle([x, y, x + 12, y + 12], fill=COLS[cid])
        txt = f"{name} ({counts[cid]})"
        dr.text((x + 18, y), txt, fill=(235, 235, 235), font=font)
        x += 30 + int(dr.textlength(txt, font=font)) + 20
    dr.text((x + 10, y), "foreign_render.py: label polygons over the frames", fill=(160, 160, 160), font=font)
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    canvas.save(path, optimize=True)
    if os.path.getsize(path) > 590_000:
        # too big as true colour: a 256-colour palette fitted to the frames plus the exact label colours
        fixed = [c for cid in (1, 2, 3) for c in COLS[cid]] + [235, 235, 235, 160, 160, 160, 20, 20, 20]
        q = canvas.quantize(colors=256 - len(fixed) // 3, method=Image.MEDIANCUT, dither=Image.NONE)
        pal = q.getpalette()[:3 * (256 - len(fixed) // 3)] + fixed
        pimg = Image.new("P", (1, 1))
        pimg.putpalette(pal + [0] * (768 - len(pal)))
        canvas.quantize(palette=pimg, dither=Image.FLOYDSTEINBERG).save(path, optimize=True)


def run(args):
    out = args.out
    img_dir = os.path.join(out, "images")
    os.makedirs(img_dir, exist_ok=True)
    n = args.n
    images, annotations = [], []
    preview_items = []
    results = []
    t0 = time.time()
    last = t0
    aid = 1
    for i in range(n):
        img, anns, sc, extra = render_one(args.seed, i, args.size, args.check)
        fname = f"{i:06d}.jpg"
        rng_q = np.random.default_rng([args.seed, i, 99])
        Image.fromarray(img).save(os.path.join(img_dir, fname), quality=int(rng_q.integers(70, 96)))
        images.append(dict(id=i + 1, file_name=fname, width=args.size, height=args.size))
        if args.check:
            check_image(anns, extra, results)
        clean = []
        for a in anns:
            a2 = {k: v for k, v in a.items() if not k.startswith("_")}
            a2["id"] = aid
            a2["image_id"] = i + 1
            aid += 1
            clean.append(a2)
        annotations += clean
        if args.preview and len(preview_items) < 6:
            preview_items.append((fname, clean, args.size))
        now = time.time()
        if now - last > 3.0 or i == n - 1:
            rate = (i + 1) / (now - t0)
            eta = (n - i - 1) / rate
            print(f"[foreign_render] {i + 1}/{n} images, {rate:.2f} img/s, ETA {int(eta // 60)}m{int(eta % 60):02d}s",
                  file=sys.stderr, flush=True)
            last = now
    coco = dict(info=dict(description="foreign_render.py (issue-17 other-renderer proxy; never for training)",
                          seed=args.seed, size=args.size),
                images=images, annotations=annotations, categories=CATS)
    write_json_atomic(os.path.join(out, "annotations.json"), coco)
    cnt = {c["name"]: sum(1 for a in annotations if a["category_id"] == c["id"]) for c in CATS}
    el = time.time() - t0
    print(f"[foreign_render] wrote {n} images and {len(annotations)} instances to {out} in {el:.1f}s "
          f"({el / n:.2f} s/image): " + ", ".join(f"{k} {v}" for k, v in cnt.items()), file=sys.stderr)
    if args.preview:
        make_preview(out, preview_items, args.preview)
        print(f"[foreign_render] preview {args.preview} ({os.path.getsize(args.preview) // 1024} KB)", file=sys.stderr)
    if args.check:
        return report_check(results, images, annotations, args.size)
    return 0


def report_check(results, images, annotations, size):
    ok = True
    # format checks
    for a in annotations:
        for p in a["segmentation"]:
            xs, ys = np.array(p[0::2]), np.array(p[1::2])
            if len(p) < 6 or len(p) % 2 or xs.min() < 0 or ys.min() < 0 or xs.max() > size or ys.max() > size:
                print(f"check: annotation {a['id']}: polygon outside the frame or malformed", file=sys.stderr)
                ok = False
        x, y, w, h = a["bbox"]
        if x < 0 or y < 0 or x + w > size + 1e-6 or y + h > size + 1e-6 or a["area"] < MIN_AREA:
            print(f"check: annotation {a['id']}: bad bbox/area", file=sys.stderr)
            ok = False
    names = {1: "Nest", 2: "QRcode", 3: "House"}
    print("check: per-class agreement of label polygons with the drawn pixels (instances >= 200 px)")
    print(f"{'class':8s} {'n':>4s} {'mean IoU(own)':>14s} {'min':>7s} {'unoccl n':>9s} {'mean IoU(drawn)':>16s} {'min':>7s}")
    for c in (1, 2, 3):
        rs = [r for r in results if r["cat"] == c and r["area"] >= 200]
        if not rs:
            print(f"{names[c]:8s} {0:4d}")
            continue
        io = [r["iou_own"] for r in rs]
        idr = [r["iou_drawn"] for r in rs if r["iou_drawn"] is not None]
        print(f"{names[c]:8s} {len(rs):4d} {np.mean(io):14.4f} {np.min(io):7.4f} {len(idr):9d} "
              f"{(np.mean(idr) if idr else float('nan')):16.4f} {(np.min(idr) if idr else float('nan')):7.4f}")
        for r in rs:
            if r["iou_own"] < 0.95 or (r["iou_drawn"] is not None and r["iou_drawn"] < 0.95) or r["outside"] > 0:
                print(f"check: FAIL {names[c]} area {r['area']} IoU(own) {r['iou_own']:.3f} "
                      f"IoU(drawn) {r['iou_drawn']} drawn-outside-own {r['outside']}", file=sys.stderr)
                ok = False
    small = [r for r in results if r["area"] < 200]
    print(f"(small instances < 200 px, not asserted: {len(small)}, mean IoU(own) "
          f"{np.mean([r['iou_own'] for r in small]) if small else float('nan'):.4f})")
    n_img = len(images)
    print(f"check: {n_img} images, {len(annotations)} instances: {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


def main(argv=None):
    ap = argparse.ArgumentParser(description="Independent renderer of nadir drone landing frames with COCO labels "
                                             "(issue-17 other-renderer proxy; never for training).")
    ap.add_argument("--out", help="output folder (images/ and annotations.json)")
    ap.add_argument("--n", type=int, default=None, help="number of images (default 400; --check: 20)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--size", type=int, default=640, help="frame side in pixels (default 640)")
    ap.add_argument("--preview", help="write a mosaic PNG of the first 6 frames with their label polygons")
    ap.add_argument("--check", action="store_true", help="render 20 frames and verify labels against an id buffer")
    args = ap.parse_args(argv)
    if args.n is None:
        args.n = 20 if args.check else 400
    if args.n < 1 or args.n > 10_000_000:
        ap.error(f"--n must be between 1 and 10000000 (got {args.n})")
    if args.seed < 0:
        ap.error(f"--seed must be >= 0 (got {args.seed})")
    if not 64 <= args.size <= 4096:
        ap.error(f"--size must be between 64 and 4096 (got {args.size})")
    tmp = None
    if args.out is None:
        if not args.check:
            ap.error("--out DIR is required")
        tmp = tempfile.TemporaryDirectory(prefix="foreign_check_")
        args.out = tmp.name
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        ap.error(f"--out {args.out}: exists and is not a directory")
    if args.preview:
        pdir = os.path.dirname(os.path.abspath(args.preview))
        if not os.path.isdir(pdir):
            ap.error(f"--preview {args.preview}: folder {pdir} does not exist")
        if not args.preview.lower().endswith(".png"):
            ap.error("--preview must name a .png file")
    try:
        os.makedirs(os.path.join(args.out, "images"), exist_ok=True)
    except OSError as e:
        ap.error(f"--out {args.out}: {e}")
    try:
        return run(args)
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
