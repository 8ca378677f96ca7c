#!/usr/bin/python3
"""Exports the PyTorch reference of AeroLite-MDNet (tests/reference/aerolite_mdnet.py, eval mode,
given weights) to ONNX for the ONNX Runtime peer of the whole-model benchmark (benchmarks/run_model.sh):

    /usr/bin/python3 benchmarks/model_onnx_export.py --weights W.safetensors --imgsz 640 --out model.onnx

Input "images" (batch, 3, N, N), batch dynamic; outputs as the model returns them: "det.0", "det.1",
"det.2" (raw head outputs, strides 8/16/32) and "seg" (mask logits, when the config has seg).

The four deformable convs are the standard ONNX DeformConv op (opset 19, default domain; inputs X, W,
offset, B, mask; attributes dilations, group, offset_group, pads, strides). torch 1.13's exporter has no
symbolic for torchvision::deform_conv2d and stops at opset 17, so this script registers one, exports at
opset 17 and then raises the default-domain opset import to 19 with the onnx package (Debian
python3-onnx), rewriting the nodes whose form changed in opsets 18/19 (Reduce* `axes` attribute -> input;
Split without sizes gets num_outputs). Any other op whose schema changed after 17 makes the script stop.

Then it checks the file with ONNX Runtime (benchmarks/ort_bench.js --verify, needs node and
benchmarks/node_modules/onnxruntime-node) on one random input: max |ONNX - PyTorch| per output is
printed and the script fails if it exceeds 1e-3 of max |PyTorch|. Because untrained weights have zero
offsets (the offset convs are zero-initialised) and fade to almost constant outputs, it also exports and
checks a copy at 128x128 whose offset convs are randomised (offsets of about a pixel, masks spread over
(0, 1)) and whose BN statistics are those of a random batch: that tests the offset / mask layout.
--no-verify skips both checks.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from model_torch import load_model  # noqa: E402  (also puts tests/reference on sys.path)
import aerolite_mdnet as ref  # noqa: E402

OPSET_EXPORT, OPSET_TARGET = 17, 19
REL_TOL = 1e-3


def deform_conv2d_symbolic(g, input, weight, offset, mask, bias, stride_h, stride_w, pad_h, pad_w,
                           dil_h, dil_w, groups, offset_groups, use_mask):
    from torch.onnx import symbolic_helper as sh
    ints = [sh._get_const(v, "i", n) for v, n in ((stride_h, "stride_h"), (stride_w, "stride_w"),
                                                  (pad_h, "pad_h"), (pad_w, "pad_w"), (dil_h, "dil_h"),
                                                  (dil_w, "dil_w"), (groups, "groups"),
                                                  (offset_groups, "offset_groups"))]
    sth, stw, ph, pw, dh, dw, gr, og = ints
    use_mask = sh._get_const(use_mask, "b", "use_mask")
    inputs = [input, weight, offset, bias] + ([mask] if use_mask else [])
    out = g.op("DeformConv", *inputs, dilations_i=[dh, dw], group_i=gr, offset_group_i=og,
               pads_i=[ph, pw, ph, pw], strides_i=[sth, stw])
    # shape for the exporter's own inference (DeformConv is unknown to it at opset 17)
    try:
        xs, ws = input.type().sizes(), weight.type().sizes()
        kh, kw = ws[2], ws[3]
        oh = (xs[2] + 2 * ph - dh * (kh - 1) - 1) // sth + 1
        ow = (xs[3] + 2 * pw - dw * (kw - 1) - 1) // stw + 1
        out.setType(input.type().with_sizes([xs[0], ws[0], oh, ow]))
    except Exception:  # noqa: BLE001 - sizes unknown: leave the type unset
        pass
    return out


class Outputs(torch.nn.Module):
    """The model with its dict output as a tuple in the model's key order (names kept by export)."""

    def __init__(self, model, keys):
        super().__init__()
        self.model, self.keys = model, keys

    def forward(self, x):
        out = self.model(x)
        return tuple(out[k] for k in self.keys)


REDUCE_AXES_TO_INPUT_18 = {"ReduceMean", "ReduceMax", "ReduceMin", "ReduceProd", "ReduceL1", "ReduceL2",
                           "ReduceLogSum", "ReduceLogSumExp", "ReduceSumSquare"}
# ops whose schema changed in opset 18 or 19 in a way that is NOT a superset of the opset-13..17 form
UNHANDLED_18_19 = {"Pad", "ScatterElements", "ScatterND", "Col2Im", "BitwiseAnd", "CenterCropPad",
                   "GroupNormalization", "LpPool", "OptionalHasElement", "OptionalGetElement"}
# forms that are unchanged apart from new optional attributes/types (fine at 19): Resize, Cast, CastLike,
# Constant, Equal, Identity, If, Loop, Reshape, Scan, Shape, Size, AveragePool, QuantizeLinear, ...


def raise_opset(path, keys):
    import onnx
    from onnx import helper, numpy_helper
    m = onnx.load(path)
    changed = {}
    for node in m.graph.node:
        if node.domain not in ("", "ai.onnx"):
            continue
        if node.op_type in REDUCE_AXES_TO_INPUT_18:
            attrs = {a.name: a for a in node.attribute}
            if "axes" in attrs:
                axes = list(attrs["axes"].ints)
                name = f"{node.name or node.output[0]}_axes"
                m.graph.initializer.append(numpy_helper.from_array(np.array(axes, np.int64), name))
                node.input.append(name)
                node.attribute.remove(attrs["axes"])
                changed[node.op_type] = changed.get(node.op_type, 0) + 1
        elif node.op_type == "Split" and len(node.input) < 2:
            if not any(a.name == "num_outputs" for a in node.attribute):
                node.attribute.append(helper.make_attribute("num_outputs", len(node.output)))
                changed["Split"] = changed.get("Split", 0) + 1
        elif node.op_type in UNHANDLED_18_19:
            raise SystemExit(f"model_onnx_export: {node.op_type} changed in opset 18/19 and is not rewritten here")
    for op in m.opset_import:
        if op.domain in ("", "ai.onnx"):
            op.version = OPSET_TARGET
    names = [n.op_type for n in m.graph.node]
    m.producer_name = "aerolite benchmarks/model_onnx_export.py (torch " + torch.__version__ + ")"
    onnx.save(m, path)
    assert [o.name for o in m.graph.output] == keys, [o.name for o in m.graph.output]
    return names.count("DeformConv"), changed, len(names)


def export(model, keys, imgsz, out):
    torch.onnx.register_custom_op_symbolic("torchvision::deform_conv2d", deform_conv2d_symbolic, OPSET_EXPORT)
    x = torch.rand(1, 3, imgsz, imgsz)
    dyn = {"images": {0: "batch"}}
    dyn.update({k: {0: "batch"} for k in keys})
    with torch.no_grad():
        try:
            # Outputs(...).eval(): the exporter restores the wrapper's training flag afterwards, recursively
            torch.onnx.export(Outputs(model, keys).eval(), (x,), out, input_names=["images"], output_names=keys,
                              opset_version=OPSET_EXPORT, dynamic_axes=dyn, do_constant_folding=True)
        except Exception as e:  # noqa: BLE001 - torch.onnx.errors.CheckerError or onnx's ValidationError
            # the exporter writes the file, then runs the ONNX checker at opset 17, which does not know
            # DeformConv (opset 19): expected; any other checker complaint is fatal
            msg = str(e)
            if "No Op registered for DeformConv" not in msg or not os.path.exists(out):
                raise
    return raise_opset(out, keys)


def verify(model, keys, imgsz, path, threads, label):
    """Runs the ONNX file in ONNX Runtime (ort_bench.js --verify) and compares with PyTorch."""
    node = shutil.which("node")
    if not node or not os.path.isdir(os.path.join(HERE, "node_modules", "onnxruntime-node")):
        print(f"model_onnx_export: {label}: NOT verified (needs node and `npm install --ignore-scripts` in benchmarks/)")
        return None
    x = torch.rand(1, 3, imgsz, imgsz, generator=torch.Generator().manual_seed(7))
    model.eval()
    with torch.no_grad():
        ref = model(x)
    with tempfile.TemporaryDirectory() as d:
        x.numpy().astype("<f4").tofile(os.path.join(d, "images.bin"))
        r = subprocess.run([node, os.path.join(HERE, "ort_bench.js"), "--model", path, "--verify", d,
                            "--threads", str(threads)], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"model_onnx_export: {label}: ONNX Runtime failed:\n{r.stderr}{r.stdout}")
        info = json.loads(r.stdout.strip().splitlines()[-1])
        worst = 0.0
        for k in keys:
            o = info["outputs"][k]
            got = np.fromfile(os.path.join(d, o["file"]), dtype="<f4").reshape(o["dims"])
            want = ref[k].numpy()
            if list(got.shape) != list(want.shape):
                raise SystemExit(f"model_onnx_export: {label}: {k} has shape {got.shape}, PyTorch {want.shape}")
            diff = float(np.abs(got - want).max())
            rel = diff / max(float(np.abs(want).max()), 1e-12)
            worst = max(worst, rel)
            print(f"  {label}: {k} {list(want.shape)}: max |ONNX Runtime - PyTorch| = {diff:.3e} "
                  f"(max |PyTorch| {np.abs(want).max():.3g}, relative {rel:.2e})")
        if worst > REL_TOL:
            raise SystemExit(f"model_onnx_export: {label}: ONNX Runtime output differs from PyTorch by "
                             f"{worst:.2e} relative (> {REL_TOL}): the export is WRONG")
        return worst


def perturbed_check(model, keys, threads, imgsz=128):
    """Untrained weights make a weak test: the offset convs are zero (offset 0, mask 0.5) and the
    activations fade through the untrained BNs, so the outputs are almost the head biases. Here the
    offset convs get random weights (offsets of about a pixel, masks spread over (0, 1)) and every BN
    gets the running statistics of a random batch, so each layer passes an O(1) signal; then the
    same export is checked."""
    g = torch.Generator().manual_seed(3)
    dcns = [m for m in model.modules() if isinstance(m, ref.DCNv2)]
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    with torch.no_grad():
        for m in dcns:
            w = m.offset.weight
            w.copy_(torch.randn(w.shape, generator=g) * (0.5 / (w.shape[1] * 9) ** 0.5))
            m.offset.bias.copy_(torch.randn(m.offset.bias.shape, generator=g) * 0.7)
        for m in bns:
            m.reset_running_stats()
            m.momentum = None  # cumulative average: the stats of the batch below
        model.train()
        model(torch.rand(2, 3, imgsz, imgsz, generator=g))
        for m in bns:
            m.momentum = ref.BN_MOMENTUM
        model.eval()
        # how much the offsets matter: the same model with zero offsets (dy, dx)
        x = torch.rand(1, 3, imgsz, imgsz, generator=g)
        out1 = model(x)
        saved = [(m.offset.weight.clone(), m.offset.bias.clone()) for m in dcns]
        for m in dcns:  # dy, dx channels only; the mask channels stay
            m.offset.weight[:2 * m.k * m.k].zero_()
            m.offset.bias[:2 * m.k * m.k].zero_()
        out0 = model(x)
        for m, (w, b) in zip(dcns, saved):
            m.offset.weight.copy_(w)
            m.offset.bias.copy_(b)
        sens = max(float((out1[k] - out0[k]).abs().max() / out1[k].abs().max()) for k in keys)
    print(f"  {imgsz}x{imgsz}, randomised offsets and BN statistics: setting the offsets to 0 would change the "
          f"PyTorch outputs by up to {sens:.3g} x max |output| (the check below depends on them)")
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "perturbed.onnx")
        export(model, keys, imgsz, p)
        verify(model, keys, imgsz, p, threads, f"{imgsz}x{imgsz}, randomised offsets")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--cfg", help="model config JSON (default: the weights' metadata)")
    ap.add_argument("--imgsz", type=int, default=640)
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=2, help="threads for the checks")
    ap.add_argument("--no-verify", action="store_true")
    a = ap.parse_args()
    if a.imgsz <= 0 or a.imgsz % 32:
        ap.error("--imgsz must be a positive multiple of 32")
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model, _ = load_model(a.weights, a.cfg)
    model.eval()
    with torch.no_grad():
        keys = list(model(torch.zeros(1, 3, 64, 64)).keys())
    tmp = a.out + ".tmp.onnx"
    n_dcn, changed, n_nodes = export(model, keys, a.imgsz, tmp)
    print(f"model_onnx_export: {n_nodes} nodes, {n_dcn} DeformConv, opset {OPSET_EXPORT} -> {OPSET_TARGET} "
          f"(rewritten for opset 18: {json.dumps(changed)}); outputs {keys}")
    if not a.no_verify:
        verify(model, keys, a.imgsz, tmp, a.threads, f"{a.imgsz}x{a.imgsz}, given weights")
        perturbed_check(model, keys, a.threads)
    os.replace(tmp, a.out)
    print(f"model_onnx_export: wrote {a.out} ({os.path.getsize(a.out) / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
