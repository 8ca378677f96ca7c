#!/usr/bin/python3
"""Helpers of check_aarch64.sh (standard library only: safetensors, weights calibration, comparisons).

  embedded_tools.py tensor OUT.safetensors SIZE SEED       random input tensor "input" (1,3,S,S) in [0,1)
  embedded_tools.py zero-heads W_IN W_OUT                  the output convs' biases set to 0
  embedded_tools.py calibrate W_ZERO RAW W_OUT             image-dependent logits (see calibrate())
  embedded_tools.py imgsz W.safetensors                    the input size recorded in the weights' config
  embedded_tools.py compare-raw A B TOL                    raw head outputs: max|a-b| <= TOL * max|a| per tensor
  embedded_tools.py compare-json A.jsonl B.jsonl [--min-detections N]
                                                           same detections (classes, boxes 0.5 px, scores 1e-3)
                                                           and the same decision and alerts, frame by frame
  embedded_tools.py same-json A.jsonl B.jsonl              identical lines except latency_ms
"""
import array
import json
import random
import struct
import sys

BOX_TOL_PX = 0.5
SCORE_TOL = 1e-3

# Output convs of the model and the raw outputs they produce (aerolite-infer --dump-raw).
HEADS = [("det.0", "detect.0", True), ("det.1", "detect.1", True), ("det.2", "detect.2", True), ("seg", "seg.logits", False)]


class St:
    """A safetensors file: header and the raw bytes of its data section."""

    def __init__(self, path):
        b = open(path, "rb").read()
        n = struct.unpack("<Q", b[:8])[0]
        self.head = b[: 8 + n]
        self.h = json.loads(b[8 : 8 + n])
        self.data = bytearray(b[8 + n :])

    def names(self):
        return [k for k in self.h if k != "__metadata__"]

    def shape(self, name):
        return self.h[name]["shape"]

    def get(self, name):
        v = self.h[name]
        if v["dtype"] != "F32":
            raise SystemExit(f"{name}: {v['dtype']} (only F32 tensors are handled)")
        o0, o1 = v["data_offsets"]
        a = array.array("f")
        a.frombytes(bytes(self.data[o0:o1]))
        if sys.byteorder != "little":
            a.byteswap()
        return a

    def put(self, name, a):
        o0, o1 = self.h[name]["data_offsets"]
        self.data[o0:o1] = a.tobytes()

    def save(self, path):
        open(path, "wb").write(self.head + bytes(self.data))


def tensor(out, size, seed):
    rng = random.Random(seed)
    a = array.array("f", (rng.random() for _ in range(3 * size * size)))
    hdr = json.dumps({"input": {"dtype": "F32", "shape": [1, 3, size, size], "data_offsets": [0, len(a) * 4]}}).encode()
    hdr += b" " * ((8 - len(hdr) % 8) % 8)
    open(out, "wb").write(struct.pack("<Q", len(hdr)) + hdr + a.tobytes())


def zero_heads(w_in, w_out):
    w = St(w_in)
    for _, conv, _ in HEADS:
        w.put(conv + ".bias", array.array("f", [0.0] * len(w.get(conv + ".bias"))))
    w.save(w_out)


def calibrate(w_zero, raw_path, w_out):
    """Freshly initialised weights detect nothing: the head's logits stay within ~1e-8 of their biases.
    Rescales every output channel c of detect.{0,1,2} and seg.logits (1x1 convs) so that on the
    calibration input logit' = t + s * (logit - mean_c) / std_c: objectness t = -5, s = 2.5 (a few
    cells pass 0.25); classes and seg t = 0, s = 2; box channels t = 0, s = 0.5. W_ZERO has the
    biases at 0 (zero-heads) so that RAW holds the image-dependent part alone."""
    w, raw = St(w_zero), St(raw_path)
    for raw_name, conv, is_det in HEADS:
        r = raw.get(raw_name)
        C = raw.shape(raw_name)[1]
        hw = len(r) // C
        W, B = w.get(conv + ".weight"), w.get(conv + ".bias")
        k = len(W) // C
        for c in range(C):
            x = r[c * hw : (c + 1) * hw]
            m = sum(x) / hw
            sd = (sum((v - m) ** 2 for v in x) / hw) ** 0.5 or 1.0
            role = c % 8 if is_det else 5
            t, s = (-5.0, 2.5) if role == 4 else (0.0, 2.0) if role > 4 else (0.0, 0.5)
            a = s / sd
            for j in range(k):
                W[c * k + j] *= a
            B[c] = t - a * m
        w.put(conv + ".weight", W)
        w.put(conv + ".bias", B)
    w.save(w_out)


def imgsz(path):
    w = St(path)
    cfg = json.loads(w.h.get("__metadata__", {}).get("config", "{}"))
    print(cfg.get("imgsz", 640))


def compare_raw(a_path, b_path, tol):
    a, b = St(a_path), St(b_path)
    ok = True
    if sorted(a.names()) != sorted(b.names()):
        print(f"raw outputs differ in names: {a.names()} vs {b.names()}")
        return False
    for name in sorted(a.names()):
        x, y = a.get(name), b.get(name)
        if a.shape(name) != b.shape(name):
            print(f"{name}: shape {a.shape(name)} vs {b.shape(name)}")
            ok = False
            continue
        m = max(abs(v) for v in x) or 1.0
        d = max(abs(p - q) for p, q in zip(x, y))
        same = sum(p == q for p, q in zip(x, y))
        good = d <= tol * m
        ok &= good
        print(f"raw {name} {a.shape(name)}: max|a| {m:.4g}, max|a-b| {d:.3g} = {d / m:.3g} x max|a| "
              f"(tolerance {tol:g}); {same}/{len(x)} values bit-identical{'' if good else '  <-- FAIL'}")
    return ok


def read_lines(p):
    return [json.loads(line) for line in open(p) if line.strip()]


def box_diff(p, q):
    return max(abs(u - v) for u, v in zip(p["box"], q["box"]))


def match(da, db):
    """Pairs detections of two runs: in order when they agree, else greedily by class and box (NMS
    order can swap detections whose scores tie to float precision). Returns pairs or None."""
    if len(da) != len(db):
        return None
    pairs = list(zip(da, db))
    if all(p["class"] == q["class"] and box_diff(p, q) <= BOX_TOL_PX and abs(p["score"] - q["score"]) <= SCORE_TOL for p, q in pairs):
        return pairs
    left = list(db)
    pairs = []
    for p in da:
        cands = [q for q in left if q["class"] == p["class"]]
        if not cands:
            return None
        q = min(cands, key=lambda q: (box_diff(p, q), abs(p["score"] - q["score"])))
        left.remove(q)
        pairs.append((p, q))
    return pairs


def compare_json(a_path, b_path, min_detections=0):
    a, b = read_lines(a_path), read_lines(b_path)
    ok = True
    if len(a) != len(b):
        print(f"{a_path}: {len(a)} lines, {b_path}: {len(b)}")
        return False
    total, worst_box, worst_score, worst_ratio, poly_diff = 0, 0.0, 0.0, 0.0, 0
    for x, y in zip(a, b):
        f = x.get("frame")
        for k in ("type", "frame", "time", "crop", "deviating", "rule", "alert", "alert_active", "dropped"):
            if x.get(k) != y.get(k):
                print(f"frame {f}: {k} {x.get(k)} vs {y.get(k)}  <-- FAIL")
                ok = False
        pairs = match(x["detections"], y["detections"])
        if pairs is None:
            print(f"frame {f}: detections differ: {len(x['detections'])} vs {len(y['detections'])} "
                  f"(classes {[d['class'] for d in x['detections']]} vs {[d['class'] for d in y['detections']]})  <-- FAIL")
            ok = False
            continue
        fb = max([box_diff(p, q) for p, q in pairs], default=0.0)
        fs = max([abs(p["score"] - q["score"]) for p, q in pairs], default=0.0)
        poly_diff += sum(p["mask_polygon"] != q["mask_polygon"] for p, q in pairs)
        if x.get("d_over_l") is not None and y.get("d_over_l") is not None:
            worst_ratio = max(worst_ratio, abs(x["d_over_l"] - y["d_over_l"]))
        total += len(pairs)
        worst_box, worst_score = max(worst_box, fb), max(worst_score, fs)
        bad = fb > BOX_TOL_PX or fs > SCORE_TOL
        ok &= not bad
        print(f"frame {f}: {len(pairs)} detections ({', '.join(sorted(set(p['class'] for p, _ in pairs))) or 'none'}), "
              f"max box diff {fb:.3g} px, max score diff {fs:.3g}; rule {x['rule']}, deviating {x['deviating']}, "
              f"d/l {x.get('d_over_l')}, alert {x['alert']}{'  <-- FAIL' if bad else ''}")
    print(f"{len(a)} frames, {total} detections: max box diff {worst_box:.3g} px (tolerance {BOX_TOL_PX}), max score diff "
          f"{worst_score:.3g} (tolerance {SCORE_TOL}), max d/l diff {worst_ratio:.3g}, {poly_diff} mask outlines not identical")
    if total < min_detections:
        print(f"only {total} detections (at least {min_detections} expected: the comparison would be trivial)  <-- FAIL")
        ok = False
    return ok


def same_json(a_path, b_path):
    a, b = read_lines(a_path), read_lines(b_path)
    for x in a + b:
        x.pop("latency_ms", None)
    if a == b:
        print(f"{a_path} and {b_path}: {len(a)} identical lines (latency_ms aside)")
        return True
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            print(f"line {i + 1} differs:\n  {json.dumps(x)[:400]}\n  {json.dumps(y)[:400]}")
            break
    else:
        print(f"{len(a)} vs {len(b)} lines")
    return False


def main(argv):
    if len(argv) < 2 or argv[1] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, args = argv[1], argv[2:]
    if cmd == "tensor":
        tensor(args[0], int(args[1]), int(args[2]))
    elif cmd == "zero-heads":
        zero_heads(args[0], args[1])
    elif cmd == "calibrate":
        calibrate(args[0], args[1], args[2])
    elif cmd == "imgsz":
        imgsz(args[0])
    elif cmd == "compare-raw":
        return 0 if compare_raw(args[0], args[1], float(args[2])) else 1
    elif cmd == "compare-json":
        n = int(args[3]) if len(args) > 3 and args[2] == "--min-detections" else 0
        return 0 if compare_json(args[0], args[1], n) else 1
    elif cmd == "same-json":
        return 0 if same_json(args[0], args[1]) else 1
    else:
        print(__doc__)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
