#!/usr/bin/python3
"""PyTorch reference implementation of AeroLite-MDNet (docs: /work/shared/docs/SPEC.md, section 1).

    /usr/bin/python3 tests/reference/aerolite_mdnet.py --check

builds the default model (models/aerolite-mdnet.json), asserts that its state_dict names and shapes
equal docs/aerolite-mdnet-tensors.txt line by line and that it has 7,881,847 trainable parameters,
and prints the parameter counts of all 16 sca/ca/seg/dcn combinations (and of modulated=false).

The model is built from a config dict with the keys of models/aerolite-mdnet.json:
nc, names, width_multiple, depth_multiple, anchors, imgsz, sca, ca, seg, dcn, modulated.
forward(x) returns {"det.0", "det.1", "det.2": raw head outputs (B, 3*(5+nc), H/s, W/s) for
s = 8, 16, 32 (not reshaped, not decoded), "seg": (B, nc, H, W) mask logits (only when seg=true)}.

Readings of the SPEC fixed here (see tests/reference/README.md, "Model fixtures"):
  * channels c_i = ceil(base_i * width / 8) * 8, base (64,128,256,512,1024); repeats
    n_i = max(round(base_n_i * depth), 1), base (3,6,9,3);
  * C3 / SCA_C3 hidden c_ = c2 // 2; Bottleneck(c_, c_) = Conv(c_,c_,1) -> Conv(c_,c_,3) (e = 1.0);
  * backbone C3s use shortcut=True; ALL neck C3s (fuse4, out3, out4, out5) and both seg C3s use
    shortcut=False (YOLOv5 head convention; the SPEC writes "no shortcut" only for fuse4/seg);
  * SCA_C3: z = cv3(cat(CA(m(cv1(x))), cv2(x))); out = SA(z);  CA = ChannelAttention(c_);
  * SPPF hidden = c1 // 2; cv2 = Conv(2*c1, c2, 1) on cat(x, y1, y2, y3);
  * DCNv2: main conv without bias, followed by BatchNorm2d(eps 1e-3, momentum 0.03) named `bn`
    and SiLU;
  * seg head: fuse4 -> c[3], fuse3 -> c[2], refine1/2/3 -> c[2]//2, c[2]//4, c[2]//8;
  * detect bias init (YOLOv5 _initialize_biases): on top of the PyTorch default conv bias,
    channel a*(5+nc)+4 += log(8/(640/s)^2) and channels a*(5+nc)+5.. += log(0.6/(nc-0.99999)).
"""
import argparse
import itertools
import json
import math
import os

import torch
import torch.nn as nn
import torch.nn.functional as F
from torchvision.ops import deform_conv2d

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
DEFAULT_CONFIG_PATH = os.path.join(REPO, "models", "aerolite-mdnet.json")
TENSORS_TXT = os.path.join(HERE, "aerolite-mdnet-tensors.txt")  # copy of shared/docs/aerolite-mdnet-tensors.txt
DEFAULT_PARAM_COUNT = 7881847

BASE_CHANNELS = (64, 128, 256, 512, 1024)
BASE_REPEATS = (3, 6, 9, 3)
STRIDES = (8, 16, 32)
BN_EPS = 1e-3
BN_MOMENTUM = 0.03
NECK_SHORTCUT = False  # YOLOv5 head convention (see module docstring)


def make_divisible(x, divisor=8):
    return int(math.ceil(x / divisor) * divisor)


def channels(width_multiple):
    return tuple(make_divisible(b * width_multiple, 8) for b in BASE_CHANNELS)


def repeats(depth_multiple):
    return tuple(max(round(n * depth_multiple), 1) for n in BASE_REPEATS)


def load_config(path=DEFAULT_CONFIG_PATH):
    with open(path) as f:
        return json.load(f)


# ----------------------------------------------------------------------------------------------
# building blocks
# ----------------------------------------------------------------------------------------------
class Conv(nn.Module):
    """Conv2d (no bias) -> BatchNorm2d(eps 1e-3, momentum 0.03) -> SiLU."""

    def __init__(self, c1, c2, k=1, s=1, p=None):
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2 if p is None else p, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=BN_EPS, momentum=BN_MOMENTUM)

    def forward(self, x):
        return F.silu(self.bn(self.conv(x)))


class ChannelAttention(nn.Module):
    """y * sigmoid(fc(GAP(y))), fc = Linear(c, c) with bias."""

    def __init__(self, c):
        super().__init__()
        self.fc = nn.Linear(c, c)

    def forward(self, y):
        s = torch.sigmoid(self.fc(y.mean((2, 3))))
        return y * s[:, :, None, None]


class SpatialAttention(nn.Module):
    """z * sigmoid(conv(cat(mean_c(z), max_c(z)))), conv = Conv2d(2, 1, 1, bias=False)."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(2, 1, 1, bias=False)

    def forward(self, z):
        v = torch.cat((z.mean(1, keepdim=True), z.amax(1, keepdim=True)), 1)
        return z * torch.sigmoid(self.conv(v))


class CA_Conv(nn.Module):
    """Conv then ChannelAttention(c2); with ca=False only the Conv (names stay `conv.*`)."""

    def __init__(self, c1, c2, k, s, p, ca=True):
        super().__init__()
        self.conv = Conv(c1, c2, k, s, p)
        self.ca = ChannelAttention(c2) if ca else None

    def forward(self, x):
        y = self.conv(x)
        return self.ca(y) if self.ca is not None else y


class DCNv2(nn.Module):
    """Modulated (or, modulated=False, plain v1) deformable conv -> BN -> SiLU.

    Tensors: `weight` (c2, c1, k, k), `offset.weight/bias` (3k^2 or 2k^2 channels, zero init), `bn.*`.
    """

    def __init__(self, c1, c2, k=3, s=2, modulated=True):
        super().__init__()
        self.k, self.s, self.p = k, s, k // 2
        self.modulated = modulated
        self.weight = nn.Parameter(torch.empty(c2, c1, k, k))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))  # nn.Conv2d's default init
        self.offset = nn.Conv2d(c1, (3 if modulated else 2) * k * k, k, s, k // 2, bias=True)
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)
        self.bn = nn.BatchNorm2d(c2, eps=BN_EPS, momentum=BN_MOMENTUM)

    def offsets_and_mask(self, x):
        om = self.offset(x)
        kk = self.k * self.k
        off = om[:, :2 * kk]  # channel 2i = dy, 2i+1 = dx of kernel position i = ky*k + kx
        mask = torch.sigmoid(om[:, 2 * kk:]) if self.modulated else None
        return off, mask

    def forward(self, x):
        off, mask = self.offsets_and_mask(x)
        y = deform_conv2d(x, off, self.weight, None, stride=self.s, padding=self.p, mask=mask)
        return F.silu(self.bn(y))


class Bottleneck(nn.Module):
    def __init__(self, c, shortcut=True):
        super().__init__()
        self.cv1 = Conv(c, c, 1)
        self.cv2 = Conv(c, c, 3)
        self.add = shortcut

    def forward(self, x):
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3(nn.Module):
    """C3 (sca=False) or SCA_C3 (sca=True: `ca` on the m-branch output, `sa` on the output)."""

    def __init__(self, c1, c2, n=1, shortcut=True, sca=False):
        super().__init__()
        c_ = c2 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c1, c_, 1)
        self.cv3 = Conv(2 * c_, c2, 1)
        self.m = nn.Sequential(*(Bottleneck(c_, shortcut) for _ in range(n)))
        self.ca = ChannelAttention(c_) if sca else None
        self.sa = SpatialAttention() if sca else None

    def forward(self, x):
        y = self.m(self.cv1(x))
        if self.ca is not None:
            y = self.ca(y)
        z = self.cv3(torch.cat((y, self.cv2(x)), 1))
        return self.sa(z) if self.sa is not None else z


class SPPF(nn.Module):
    def __init__(self, c1, c2, k=5):
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(4 * c_, c2, 1)
        self.k = k

    def forward(self, x):
        x = self.cv1(x)
        y1 = F.max_pool2d(x, self.k, 1, self.k // 2)
        y2 = F.max_pool2d(y1, self.k, 1, self.k // 2)
        y3 = F.max_pool2d(y2, self.k, 1, self.k // 2)
        return self.cv2(torch.cat((x, y1, y2, y3), 1))


def up(x):
    return F.interpolate(x, scale_factor=2, mode="nearest")


def down_block(c1, c2, dcn, modulated):
    return DCNv2(c1, c2, 3, 2, modulated) if dcn else Conv(c1, c2, 3, 2)


# ----------------------------------------------------------------------------------------------
# the network
# ----------------------------------------------------------------------------------------------
class Backbone(nn.Module):
    def __init__(self, c, n, cfg):
        super().__init__()
        sca, dcn, mod = cfg["sca"], cfg["dcn"], cfg["modulated"]
        self.stem = CA_Conv(3, c[0], 6, 2, 2, ca=cfg["ca"])
        self.down1 = down_block(c[0], c[1], dcn, mod)
        self.stage1 = C3(c[1], c[1], n[0], True, sca)
        self.down2 = down_block(c[1], c[2], dcn, mod)
        self.stage2 = C3(c[2], c[2], n[1], True, sca)
        self.down3 = down_block(c[2], c[3], dcn, mod)
        self.stage3 = C3(c[3], c[3], n[2], True, sca)
        self.down4 = down_block(c[3], c[4], dcn, mod)
        self.stage4 = C3(c[4], c[4], n[0], True, sca)
        self.sppf = SPPF(c[4], c[4], 5)

    def forward(self, x):
        x = self.stage1(self.down1(self.stem(x)))
        p3 = self.stage2(self.down2(x))
        p4 = self.stage3(self.down3(p3))
        p5 = self.sppf(self.stage4(self.down4(p4)))
        return p3, p4, p5


class Neck(nn.Module):
    def __init__(self, c, n, cfg):
        super().__init__()
        sca = cfg["sca"]
        self.reduce5 = Conv(c[4], c[3], 1)
        self.fuse4 = C3(2 * c[3], c[3], n[0], NECK_SHORTCUT, sca)
        self.reduce4 = Conv(c[3], c[2], 1)
        self.out3 = C3(2 * c[2], c[2], n[0], NECK_SHORTCUT, sca)
        self.down3 = Conv(c[2], c[2], 3, 2)
        self.out4 = C3(2 * c[2], c[3], n[0], NECK_SHORTCUT, sca)
        self.down4 = Conv(c[3], c[3], 3, 2)
        self.out5 = C3(2 * c[3], c[4], n[0], NECK_SHORTCUT, sca)

    def forward(self, p3, p4, p5):
        r5 = self.reduce5(p5)
        f4 = self.fuse4(torch.cat((up(r5), p4), 1))
        r4 = self.reduce4(f4)
        o3 = self.out3(torch.cat((up(r4), p3), 1))
        o4 = self.out4(torch.cat((self.down3(o3), r4), 1))
        o5 = self.out5(torch.cat((self.down4(o4), r5), 1))
        return o3, o4, o5


class SegHead(nn.Module):
    def __init__(self, c, n, nc):
        super().__init__()
        self.fuse4 = C3(c[4] + c[3], c[3], n[0], False)
        self.fuse3 = C3(c[3] + c[2], c[2], n[0], False)
        self.refine1 = Conv(c[2], c[2] // 2, 1)
        self.refine2 = Conv(c[2] // 2, c[2] // 4, 1)
        self.refine3 = Conv(c[2] // 4, c[2] // 8, 1)
        self.logits = nn.Conv2d(c[2] // 8, nc, 1, bias=True)

    def forward(self, o3, o4, o5):
        s4 = self.fuse4(torch.cat((up(o5), o4), 1))
        s3 = self.fuse3(torch.cat((up(s4), o3), 1))
        r = up(self.refine1(s3))
        r = up(self.refine2(r))
        r = up(self.refine3(r))
        return self.logits(r)


class AeroLiteMDNet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = dict(cfg)
        nc = cfg["nc"]
        self.nc = nc
        self.na = len(cfg["anchors"][0]) // 2
        self.no = 5 + nc
        c = channels(cfg["width_multiple"])
        n = repeats(cfg["depth_multiple"])
        self.c, self.n = c, n
        self.backbone = Backbone(c, n, cfg)
        self.neck = Neck(c, n, cfg)
        self.detect = nn.ModuleList(nn.Conv2d(ci, self.na * self.no, 1, bias=True)
                                    for ci in (c[2], c[3], c[4]))
        self.seg = SegHead(c, n, nc) if cfg["seg"] else None
        self.register_buffer("anchors", torch.tensor(cfg["anchors"], dtype=torch.float32).view(-1, self.na, 2),
                             persistent=False)
        self._initialize_biases()

    def _initialize_biases(self):
        """YOLOv5 Detect._initialize_biases (cf=None), on top of the default conv bias init."""
        with torch.no_grad():
            for conv, s in zip(self.detect, STRIDES):
                b = conv.bias.view(self.na, -1)
                b[:, 4] += math.log(8 / (640 / s) ** 2)
                b[:, 5:5 + self.nc] += math.log(0.6 / (self.nc - 0.99999))

    def forward(self, x):
        p3, p4, p5 = self.backbone(x)
        o3, o4, o5 = self.neck(p3, p4, p5)
        out = {f"det.{i}": conv(o) for i, (conv, o) in enumerate(zip(self.detect, (o3, o4, o5)))}
        if self.seg is not None:
            out["seg"] = self.seg(o3, o4, o5)
        return out


def n_trainable(model):
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def state_shapes(model):
    """[(name, shape)] of the state_dict in order, without num_batches_tracked."""
    return [(k, tuple(v.shape)) for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")]


def variant(cfg, **kw):
    c = dict(cfg)
    c.update(kw)
    return c


# ----------------------------------------------------------------------------------------------
# --check
# ----------------------------------------------------------------------------------------------
def check(tensors_txt=TENSORS_TXT):
    torch.manual_seed(0)
    cfg = load_config()
    model = AeroLiteMDNet(cfg)
    got = [f"{k} {'x'.join(map(str, s))}" for k, s in state_shapes(model)]
    with open(tensors_txt) as f:
        want = [ln.strip() for ln in f if ln.strip()]
    for i, (g, w) in enumerate(zip(got, want)):
        assert g == w, f"tensors file line {i + 1}: model has '{g}', file has '{w}'"
    assert len(got) == len(want), f"model has {len(got)} tensors, file has {len(want)}"
    count = n_trainable(model)
    assert count == DEFAULT_PARAM_COUNT, f"trainable parameters {count} != {DEFAULT_PARAM_COUNT}"
    print(f"default model: {len(got)} state_dict tensors match {tensors_txt} line by line")
    print(f"default model: {count:,} trainable parameters (SPEC: {DEFAULT_PARAM_COUNT:,})")
    # quick forward at a small size: output shapes
    with torch.no_grad():
        out = model.eval()(torch.rand(1, 3, 64, 64))
    print("forward 1x3x64x64:", ", ".join(f"{k} {tuple(v.shape)}" for k, v in out.items()))
    print()
    print(f"width {cfg['width_multiple']}, depth {cfg['depth_multiple']}, nc {cfg['nc']}: channels "
          f"{channels(cfg['width_multiple'])}, repeats {repeats(cfg['depth_multiple'])}")
    print("| sca | ca | seg | dcn | trainable params |")
    print("|---|---|---|---|---:|")
    for sca, ca, seg, dcn in itertools.product((True, False), repeat=4):
        m = AeroLiteMDNet(variant(cfg, sca=sca, ca=ca, seg=seg, dcn=dcn))
        print(f"| {int(sca)} | {int(ca)} | {int(seg)} | {int(dcn)} | {n_trainable(m):,} |")
    m = AeroLiteMDNet(variant(cfg, modulated=False))
    print(f"default with modulated=false (DCNv1): {n_trainable(m):,}")


def write_counts(path):
    """Trainable parameter counts of all sca/ca/seg/dcn/modulated variants at default width, as JSON
    (read by tests/test_model.cpp)."""
    cfg = load_config()
    rows = []
    for sca, ca, seg, dcn, mod in itertools.product((True, False), repeat=5):
        if not dcn and not mod:
            continue  # modulated only matters with dcn
        m = AeroLiteMDNet(variant(cfg, sca=sca, ca=ca, seg=seg, dcn=dcn, modulated=mod))
        rows.append({"sca": sca, "ca": ca, "seg": seg, "dcn": dcn, "modulated": mod, "params": n_trainable(m)})
    with open(path + ".tmp", "w") as f:
        json.dump({"generator": "tests/reference/aerolite_mdnet.py --write-counts", "variants": rows}, f, indent=1)
    os.replace(path + ".tmp", path)
    print(f"wrote {path} ({len(rows)} variants)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="verify against the tensors file; print counts")
    ap.add_argument("--tensors", default=TENSORS_TXT)
    ap.add_argument("--write-counts", metavar="JSON", help="write the parameter counts of all variants")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.check:
        check(args.tensors)
    if args.write_counts:
        write_counts(args.write_counts)
    if not (args.check or args.write_counts):
        ap.print_help()


if __name__ == "__main__":
    main()
