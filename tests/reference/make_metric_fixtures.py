#!/usr/bin/python3
"""Validation-metric fixtures: a numpy port of YOLOv5 v7.0's val.py / utils/metrics.py.

Writes tests/reference/fixtures/metrics_cases.json (see tests/reference/README.md, "Metric
fixtures"). The port follows YOLOv5 v7.0 step by step:

* box_iou: float32 arithmetic as torch does it on float32 tensors, eps = 1e-7 in the union.
* process_batch (val.py): for each IoU threshold (float32 torch.linspace(0.5, 0.95, 10)) the
  (label, detection) pairs with IoU >= t and equal class, sorted by IoU descending
  (argsort()[::-1]), then np.unique(detection, return_index) (best label per detection, result
  ordered by detection index), then np.unique(label, return_index) WITHOUT re-sorting (per label
  the detection of lowest index among those left, not the one of highest IoU).
* ConfusionMatrix.process_batch (conf 0.25, iou_thres 0.45): class-agnostic matching, with the
  re-sort before the label step; unmatched detections count as background FPs only when the
  image has at least one match; images without predictions take the detections=None path;
  images without labels are not passed to it at all (val.py calls it only when nl > 0).
* ap_per_class / compute_ap / smooth: verbatim semantics (eps 1e-16, np.interp left=0 / left=1,
  101-point np.trapz, smooth(f=0.1) argmax of the class-mean F1).

Usage: /usr/bin/python3 tests/reference/make_metric_fixtures.py [--out FILE]
"""
import argparse
import json
import os
import sys

import numpy as np

NC = 3
IMG = 640.0
CONF_THRES = 0.25
IOU_THRES = 0.45
# torch.linspace(0.5, 0.95, 10) in float32 (equal to np.float32(0.5 + 0.05 k) for every k).
IOUV = np.linspace(0.5, 0.95, 10).astype(np.float32)

# Robustness margins for the generated data (see check_image / check_case).
IOU_MARGIN = 1e-4     # every non-zero IoU this far from 0.45 and from each threshold
IOU_GAP = 1e-5        # IoUs sharing a label or a detection differ by at least this
CONF_GAP = 1e-5       # confidences of a case differ by at least this


# ---------------------------------------------------------------------------------------------
# YOLOv5 port
# ---------------------------------------------------------------------------------------------

def box_iou(box1, box2, eps=1e-7):
    """utils/metrics.py box_iou on float32 tensors: box1 (N,4), box2 (M,4) xyxy -> (N,M) float32."""
    box1 = np.asarray(box1, np.float32).reshape(-1, 4)
    box2 = np.asarray(box2, np.float32).reshape(-1, 4)
    a1, a2 = box1[:, None, :2], box1[:, None, 2:]
    b1, b2 = box2[None, :, :2], box2[None, :, 2:]
    wh = (np.minimum(a2, b2) - np.maximum(a1, b1)).clip(0)
    inter = wh[..., 0] * wh[..., 1]
    area1 = (a2 - a1)[..., 0] * (a2 - a1)[..., 1]
    area2 = (b2 - b1)[..., 0] * (b2 - b1)[..., 1]
    return inter / (area1 + area2 - inter + np.float32(eps))


def box_iou64(box1, box2):
    """Plain float64 IoU, only used for the robustness checks."""
    box1 = np.asarray(box1, np.float64).reshape(-1, 4)
    box2 = np.asarray(box2, np.float64).reshape(-1, 4)
    a1, a2 = box1[:, None, :2], box1[:, None, 2:]
    b1, b2 = box2[None, :, :2], box2[None, :, 2:]
    wh = (np.minimum(a2, b2) - np.maximum(a1, b1)).clip(0)
    inter = wh[..., 0] * wh[..., 1]
    area1 = (a2 - a1)[..., 0] * (a2 - a1)[..., 1]
    area2 = (b2 - b1)[..., 0] * (b2 - b1)[..., 1]
    return inter / (area1 + area2 - inter)


def process_batch(detections, labels, iouv):
    """val.py (v7.0) process_batch. detections (N,6) x1,y1,x2,y2,conf,cls; labels (M,5) cls,x1,y1,x2,y2.
    Returns correct (N, len(iouv)) bool."""
    detections = np.asarray(detections, np.float32).reshape(-1, 6)
    labels = np.asarray(labels, np.float32).reshape(-1, 5)
    correct = np.zeros((detections.shape[0], iouv.shape[0])).astype(bool)
    iou = box_iou(labels[:, 1:], detections[:, :4])
    correct_class = labels[:, 0:1] == detections[:, 5]
    for i in range(len(iouv)):
        x = np.nonzero((iou >= iouv[i]) & correct_class)  # same (row-major) order as torch.where
        if x[0].shape[0]:
            matches = np.concatenate((np.stack(x, 1).astype(np.float32), iou[x[0], x[1]][:, None]), 1)
            if x[0].shape[0] > 1:
                matches = matches[matches[:, 2].argsort()[::-1]]
                matches = matches[np.unique(matches[:, 1], return_index=True)[1]]
                # (no re-sort here in YOLOv5 v7.0)
                matches = matches[np.unique(matches[:, 0], return_index=True)[1]]
            correct[matches[:, 1].astype(int), i] = True
    return correct


class ConfusionMatrix:
    """utils/metrics.py ConfusionMatrix (v7.0), matrix[predicted][true], last index background."""

    def __init__(self, nc, conf=CONF_THRES, iou_thres=IOU_THRES):
        self.matrix = np.zeros((nc + 1, nc + 1))
        self.nc = nc
        self.conf = conf
        self.iou_thres = iou_thres

    def process_batch(self, detections, labels):
        if detections is None:  # labels = label classes only
            gt_classes = np.asarray(labels).astype(int)
            for gc in gt_classes:
                self.matrix[self.nc, gc] += 1  # background FN
            return

        detections = np.asarray(detections, np.float32).reshape(-1, 6)
        labels = np.asarray(labels, np.float32).reshape(-1, 5)
        # torch compares a float32 tensor with a Python scalar in float32
        detections = detections[detections[:, 4] > np.float32(self.conf)]
        gt_classes = labels[:, 0].astype(int)
        detection_classes = detections[:, 5].astype(int)
        iou = box_iou(labels[:, 1:], detections[:, :4])

        x = np.nonzero(iou > np.float32(self.iou_thres))
        if x[0].shape[0]:
            matches = np.concatenate((np.stack(x, 1).astype(np.float32), iou[x[0], x[1]][:, None]), 1)
            if x[0].shape[0] > 1:
                matches = matches[matches[:, 2].argsort()[::-1]]
                matches = matches[np.unique(matches[:, 1], return_index=True)[1]]
                matches = matches[matches[:, 2].argsort()[::-1]]
                matches = matches[np.unique(matches[:, 0], return_index=True)[1]]
        else:
            matches = np.zeros((0, 3))

        n = matches.shape[0] > 0
        m0, m1, _ = matches.transpose().astype(int)
        for i, gc in enumerate(gt_classes):
            j = m0 == i
            if n and sum(j) == 1:
                self.matrix[detection_classes[m1[j]], gc] += 1  # correct
            else:
                self.matrix[self.nc, gc] += 1  # true background

        if n:
            for i, dc in enumerate(detection_classes):
                if not any(m1 == i):
                    self.matrix[dc, self.nc] += 1  # predicted background


def smooth(y, f=0.05):
    nf = round(len(y) * f * 2) // 2 + 1  # number of filter elements (odd)
    p = np.ones(nf // 2)
    yp = np.concatenate((p * y[0], y, p * y[-1]), 0)
    return np.convolve(yp, np.ones(nf) / nf, mode='valid')


def compute_ap(recall, precision):
    mrec = np.concatenate(([0.0], recall, [1.0]))
    mpre = np.concatenate(([1.0], precision, [0.0]))
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))  # precision envelope
    x = np.linspace(0, 1, 101)  # 101-point interp (COCO)
    ap = np.trapz(np.interp(x, mrec, mpre), x)
    return ap, mpre, mrec


def ap_per_class(tp, conf, pred_cls, target_cls, eps=1e-16, _debug=None):
    i = np.argsort(-conf)
    tp, conf, pred_cls = tp[i], conf[i], pred_cls[i]

    unique_classes, nt = np.unique(target_cls, return_counts=True)
    nc = unique_classes.shape[0]

    px = np.linspace(0, 1, 1000)
    ap, p, r = np.zeros((nc, tp.shape[1])), np.zeros((nc, 1000)), np.zeros((nc, 1000))
    for ci, c in enumerate(unique_classes):
        i = pred_cls == c
        n_l = nt[ci]
        n_p = i.sum()
        if n_p == 0 or n_l == 0:
            continue
        fpc = (1 - tp[i]).cumsum(0)
        tpc = tp[i].cumsum(0)
        recall = tpc / (n_l + eps)
        r[ci] = np.interp(-px, -conf[i], recall[:, 0], left=0)
        precision = tpc / (tpc + fpc)
        p[ci] = np.interp(-px, -conf[i], precision[:, 0], left=1)
        for j in range(tp.shape[1]):
            ap[ci, j], _, _ = compute_ap(recall[:, j], precision[:, j])

    f1 = 2 * p * r / (p + r + eps)
    sm = smooth(f1.mean(0), 0.1)
    i = sm.argmax()  # max F1 index
    if _debug is not None:
        _debug.update(p_curve=p, r_curve=r, smoothed=sm, best=int(i))
    p, r, f1 = p[:, i], r[:, i], f1[:, i]
    tp = (r * nt).round()
    fp = (tp / (p + eps) - tp).round()
    return tp, fp, p, r, f1, ap, unique_classes.astype(int)


# ---------------------------------------------------------------------------------------------
# Case data
# ---------------------------------------------------------------------------------------------

def f32(v):
    return float(np.float32(v))


def rand_box(rs, wmin=24.0, wmax=180.0):
    w, h = rs.uniform(wmin, wmax), rs.uniform(wmin, wmax)
    x1, y1 = rs.uniform(0, IMG - w), rs.uniform(0, IMG - h)
    return [f32(x1), f32(y1), f32(x1 + w), f32(y1 + h)]


def jitter_box(rs, box, target):
    """A box whose IoU with `box` is about `target` (random direction, bisection on the scale)."""
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    d = rs.normal(size=4) * np.array([w, h, w, h])
    d /= np.abs(d).max()

    def make(s):
        return [x1 + s * d[0] * w, y1 + s * d[1] * h, x2 + s * d[2] * w, y2 + s * d[3] * h]

    lo, hi = 0.0, 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        b = make(mid)
        ok = b[2] - b[0] > 2 and b[3] - b[1] > 2
        if ok and box_iou64([box], [b])[0, 0] > target:
            lo = mid
        else:
            hi = mid
    return [f32(v) for v in make(lo)]


def pairs_ok(labels, preds):
    """IoU robustness of one image: far from every threshold and 0.45, no near-ties among the IoUs
    that share a label or a detection, float32 and float64 IoU agree."""
    if not labels or not preds:
        return True
    lb = np.array([l[1:] for l in labels], np.float64)
    pb = np.array([p[2:] for p in preds], np.float64)
    i32 = box_iou(lb, pb).astype(np.float64)
    i64 = box_iou64(lb, pb)
    if np.abs(i32 - i64).max() > 1e-6:
        return False
    thr = np.concatenate((IOUV.astype(np.float64), 0.5 + 0.05 * np.arange(10), [IOU_THRES, np.float32(IOU_THRES)]))
    nz = i64[i64 > 0]
    if nz.size and np.abs(nz[:, None] - thr[None]).min() < IOU_MARGIN:
        return False
    for rows in (i64, i64.T):
        for row in rows:
            v = np.sort(row[row > 0])
            if v.size > 1 and np.diff(v).min() < IOU_GAP:
                return False
    return True


def confs_ok(confs, new):
    return abs(new - CONF_THRES) > 1e-3 and all(abs(new - c) > CONF_GAP for c in confs)


def draw_conf(rs, confs, lo, hi):
    while True:
        c = f32(rs.uniform(lo, hi))
        if confs_ok(confs, c):
            confs.append(c)
            return c


def pred(cls, score, box):
    return [int(cls), score] + list(box)


def jittered_image(rs, confs, classes, n_fp, iou_range=(0.3, 0.99), dup_prob=0.15, wrong_cls_prob=0.1,
                   miss_prob=0.1, fp_classes=(0, 1, 2), pred_classes=None, tries=200):
    """labels of the given classes; per label 0-2 jittered predictions; n_fp random boxes."""
    for _ in range(tries):
        labels = [[int(c)] + rand_box(rs) for c in classes]
        preds, cl = [], list(confs)
        for lab in labels:
            k = 0 if rs.uniform() < miss_prob else (2 if rs.uniform() < dup_prob else 1)
            for _ in range(k):
                c = lab[0]
                if rs.uniform() < wrong_cls_prob:
                    c = int(rs.choice([x for x in range(NC) if x != c]))
                if pred_classes is not None and c not in pred_classes:
                    continue
                t = rs.uniform(*iou_range)
                # higher IoU tends to come with a higher score, with a lot of noise
                s = draw_conf(rs, cl, 0.0, 1.0) if rs.uniform() < 0.3 else None
                if s is None:
                    while True:
                        s = f32(np.clip(0.6 * t + 0.4 * rs.uniform() - 0.1 * rs.uniform(), 0.002, 0.998))
                        if confs_ok(cl, s):
                            cl.append(s)
                            break
                preds.append(pred(c, s, jitter_box(rs, lab[1:], t)))
        for _ in range(n_fp):
            preds.append(pred(int(rs.choice(fp_classes)), draw_conf(rs, cl, 0.001, 0.7), rand_box(rs)))
        order = rs.permutation(len(preds))
        preds = [preds[i] for i in order]
        if pairs_ok(labels, preds):
            confs[:] = cl
            return {"preds": preds, "labels": labels}
    raise RuntimeError("could not draw a robust image")


def case_perfect(seed=1):
    rs = np.random.RandomState(seed)
    confs, images = [], []
    cls_sets = [[0, 1], [2, 0, 1], [1, 2]]
    for k, classes in enumerate(cls_sets):
        for _ in range(200):
            labels = [[c] + rand_box(rs) for c in classes]
            cl = list(confs)
            preds = [pred(l[0], draw_conf(rs, cl, 0.55, 0.99), l[1:]) for l in labels]
            if k == 0:  # false positive of class 0 with a score among the true positives
                preds.append(pred(0, draw_conf(rs, cl, 0.6, 0.9), rand_box(rs)))
            if k == 2:  # low-score false positive of class 1
                preds.append(pred(1, draw_conf(rs, cl, 0.3, 0.5), rand_box(rs)))
            if pairs_ok(labels, preds):
                confs[:] = cl
                images.append({"preds": preds, "labels": labels})
                break
        else:
            raise RuntimeError("case 1")
    return images


def case_random(seed=2):
    rs = np.random.RandomState(seed)
    confs, images = [], []
    for _ in range(20):
        nl = rs.randint(2, 7)
        classes = rs.randint(0, NC, size=nl).tolist()
        images.append(jittered_image(rs, confs, classes, n_fp=rs.randint(0, 3)))
    return images


def case_class_without_preds(seed=3):
    rs = np.random.RandomState(seed)
    confs, images = [], []
    for k in range(5):
        classes = [0, 1, 2] if k % 2 == 0 else rs.randint(0, NC, size=3).tolist()
        images.append(jittered_image(rs, confs, classes, n_fp=1, wrong_cls_prob=0.0, fp_classes=(0, 1),
                                     pred_classes=(0, 1)))
    return images


def case_pred_class_without_labels(seed=4):
    rs = np.random.RandomState(seed)
    confs, images = [], []
    for k in range(5):
        classes = rs.randint(0, 2, size=rs.randint(2, 5)).tolist()
        for _ in range(200):
            cl = list(confs)
            img = jittered_image(rs, cl, classes, n_fp=1, wrong_cls_prob=0.0, fp_classes=(0, 1, 2))
            # a class-2 detection on top of a label (counts in the confusion matrix, not in AP)
            lab = img["labels"][rs.randint(len(img["labels"]))]
            img["preds"].append(pred(2, draw_conf(rs, cl, 0.3, 0.95), jitter_box(rs, lab[1:], rs.uniform(0.5, 0.9))))
            img["preds"].append(pred(2, draw_conf(rs, cl, 0.01, 0.95), rand_box(rs)))
            if pairs_ok(img["labels"], img["preds"]):
                confs[:] = cl
                images.append(img)
                break
        else:
            raise RuntimeError("case 4")
    return images


def case_duplicates(seed=5):
    """Hand-made geometry; scores drawn from the seed."""
    rs = np.random.RandomState(seed)
    confs = []

    def c(lo=0.3, hi=0.99):
        return draw_conf(rs, confs, lo, hi)

    images = []
    # Image 0: three class-0 detections of one label, IoU ~0.62 / ~0.91 / ~0.78 (in this order).
    # Per threshold the label goes to the lowest detection index among the candidates:
    # det0 at 0.50-0.60, det1 at 0.65-0.90, nobody at 0.95.
    L = [100.0, 100.0, 200.0, 200.0]
    images.append({"labels": [[0] + L],
                   "preds": [pred(0, c(), [100.0, 100.0, 200.0, 200.0 + 61.0]),   # IoU 100/161 = 0.621
                             pred(0, c(), [100.0, 100.0, 200.0, 210.0]),          # 100/110 = 0.909
                             pred(0, c(), [93.0, 100.0, 221.0, 200.0])]})         # 100/128 = 0.781
    # Image 1: two class-1 labels side by side. det0 and det1 both prefer label 0, so after the
    # detection step both point at label 0, det0 keeps it and det1 is unmatched, although label 1
    # (IoU ~0.56 with det1) is free. det2 (class 2) sits on label 1: no TP, but the confusion
    # matrix (class-agnostic) counts it as predicted 2 / true 1.
    images.append({"labels": [[1, 100.0, 300.0, 200.0, 400.0], [1, 150.0, 300.0, 250.0, 400.0]],
                   "preds": [pred(1, c(), [104.0, 302.0, 204.0, 399.0]),
                             pred(1, c(), [122.0, 300.0, 222.0, 401.0]),
                             pred(2, c(), [151.0, 301.0, 251.0, 398.0])]})
    # Image 2: two near-identical class-2 detections of one label, IoU ~0.957 (index 0) and ~0.976
    # (index 1). det0 wins at every threshold (lowest index); the confusion matrix takes det1
    # (highest IoU, re-sorted) and counts det0 as a background FP.
    images.append({"labels": [[2, 300.0, 300.0, 400.0, 420.0]],
                   "preds": [pred(2, c(), [300.0, 300.0, 400.0, 425.2]),
                             pred(2, c(), [300.0, 300.0, 400.0, 417.1])]})
    # Image 3: a duplicate pair with a low-score copy below the confusion threshold (0.25).
    images.append({"labels": [[0, 400.0, 50.0, 520.0, 150.0]],
                   "preds": [pred(0, c(0.5, 0.9), [402.0, 52.0, 521.0, 151.0]),
                             pred(0, c(0.05, 0.2), [398.0, 47.0, 518.0, 154.0])]})
    for img in images:
        img["preds"] = [[p[0], p[1]] + [f32(v) for v in p[2:]] for p in img["preds"]]
        img["labels"] = [[l[0]] + [f32(v) for v in l[1:]] for l in img["labels"]]
        assert pairs_ok(img["labels"], img["preds"]), img
    return images


def case_empty_images(seed=6):
    rs = np.random.RandomState(seed)
    confs, images = [], []
    images.append(jittered_image(rs, confs, rs.randint(0, NC, size=3).tolist(), n_fp=1, miss_prob=0.0))
    images.append({"labels": [[int(c)] + rand_box(rs) for c in (0, 2)], "preds": []})  # no predictions
    images.append({"labels": [], "preds": [pred(int(rs.randint(NC)), draw_conf(rs, confs, 0.01, 0.95), rand_box(rs))
                                           for _ in range(3)]})  # no labels
    images.append(jittered_image(rs, confs, rs.randint(0, NC, size=4).tolist(), n_fp=1, miss_prob=0.0))
    return images


CASES = [
    ("perfect_plus_fp", 1, case_perfect,
     "3 images, every label predicted exactly, plus a class-0 FP among the TP scores and a low-score class-1 FP"),
    ("random_jitter", 2, case_random,
     "20 images, random labels, jittered copies (target IoU 0.3-0.99, some duplicates, misses, wrong classes) and random FPs"),
    ("class_without_preds", 3, case_class_without_preds,
     "class 2 has labels but never a prediction (AP 0, P 0, R 0)"),
    ("pred_class_without_labels", 4, case_pred_class_without_labels,
     "labels of classes 0/1 only; class-2 predictions (some on labels) are ignored by ap_per_class"),
    ("duplicates", 5, case_duplicates,
     "several detections of one label; the lowest detection index among the candidates wins per threshold"),
    ("empty_images", 6, case_empty_images,
     "an image with labels and no predictions, an image with predictions and no labels, two normal images"),
]


# ---------------------------------------------------------------------------------------------
# Evaluation of a case, the way val.py accumulates it
# ---------------------------------------------------------------------------------------------

def to_det(preds):
    return np.array([p[2:] + [p[1], p[0]] for p in preds], np.float32).reshape(-1, 6)


def to_lab(labels):
    return np.array(labels, np.float32).reshape(-1, 5)


def evaluate_case(images):
    cm = ConfusionMatrix(NC)
    stats = []
    for img in images:
        det, lab = to_det(img["preds"]), to_lab(img["labels"])
        nl, npr = lab.shape[0], det.shape[0]
        correct = np.zeros((npr, 10), bool)
        if npr == 0:
            if nl:
                stats.append((correct, np.zeros(0, np.float32), np.zeros(0, np.float32), lab[:, 0]))
                cm.process_batch(None, lab[:, 0])
            img["correct"] = []
            continue
        if nl:
            correct = process_batch(det, lab, IOUV)
            cm.process_batch(det, lab)
        stats.append((correct, det[:, 4], det[:, 5], lab[:, 0]))
        img["correct"] = [[bool(v) for v in row] for row in correct]
    stats = [np.concatenate(x, 0) for x in zip(*stats)]
    assert stats[0].any()  # val.py computes the metrics only then
    dbg = {}
    tp, fp, p, r, f1, ap, classes = ap_per_class(*stats, _debug=dbg)
    check_argmax(dbg, len(classes))
    res = {"classes": [int(c) for c in classes], "p": p.tolist(), "r": r.tolist(), "f1": f1.tolist(),
           "ap": ap.tolist(), "mp": float(p.mean()), "mr": float(r.mean()), "mf1": float(f1.mean()),
           "map50": float(ap[:, 0].mean()), "map": float(ap.mean()), "tp": tp.tolist(), "fp": fp.tolist()}
    return res, cm.matrix.tolist(), stats


def check_argmax(dbg, ncls, eps=1e-16):
    """The best-F1 index must not depend on rounding: recompute the smoothed mean F1 another way
    (px = i/999, per-class terms divided before summing, window summed then divided) and require
    the same argmax, and no earlier index within 1e-9 of the maximum."""
    s = dbg["smoothed"]
    best = dbg["best"]
    assert best == 0 or s[:best].max() < s[best] - 1e-9, "near-tie before the best F1 index"
    p, r = dbg["p_curve"], dbg["r_curve"]
    f1m = np.zeros(1000)
    for c in range(ncls):
        f1m += 2 * p[c] * r[c] / (p[c] + r[c] + eps) / ncls
    pad = np.concatenate((np.full(50, f1m[0]), f1m, np.full(50, f1m[-1])))
    alt = np.array([pad[i:i + 101].sum() / 101 for i in range(1000)])
    assert int(alt.argmax()) == best, (int(alt.argmax()), best)


def compute_ap_cases():
    def from_tp(tp, n_l):
        tp = np.asarray(tp, bool)
        tpc, fpc = tp.cumsum(), (1 - tp).cumsum()
        return (tpc / (n_l + 1e-16)).tolist(), (tpc / (tpc + fpc)).tolist()

    cases = []
    cases.append(("monotone", [0.1, 0.2, 0.4, 0.6, 0.8], [1.0, 0.9, 0.8, 0.6, 0.5]))
    rec, pre = from_tp([0, 1, 1, 0, 1, 1, 0, 0, 1, 1, 0], 7)
    cases.append(("non_monotone", rec, pre))
    rec, pre = from_tp([1, 0, 1, 1, 0, 0, 1, 0, 1, 0, 0, 1], 11)
    cases.append(("recall_below_one", rec, pre))
    cases.append(("perfect_recall_one", [0.25, 0.5, 0.75, 1.0], [1.0, 1.0, 1.0, 1.0]))
    # n_l = 20: recall steps of 0.05 land on the 101-point grid (0.35, 0.70, 0.95 are points where
    # np.linspace(0,1,101) is one ulp above k/100); a FP after each makes the envelope jump there;
    # the first prediction is a FP (recall 0 repeated).
    tp = [0] + [1] * 7 + [0] + [1] * 7 + [0, 0] + [1] * 5 + [0]
    rec, pre = from_tp(tp, 20)
    cases.append(("grid_jumps", rec, pre))
    out = []
    for name, rec, pre in cases:
        ap, _, _ = compute_ap(np.array(rec), np.array(pre))
        out.append({"name": name, "recall": rec, "precision": pre, "ap": float(ap)})
    return out


def format_doc(doc):
    """JSON with one image / result block per line (plain json.dumps floats: shortest repr that
    round-trips, i.e. full precision)."""
    d = lambda v: json.dumps(v, separators=(",", ":"))
    lines = ["{"]
    for k in ("generator", "numpy", "iouv", "conf_thres", "iou_thres"):
        lines.append(f" {d(k)}: {d(doc[k])},")
    lines.append(' "cases": [')
    for ci, case in enumerate(doc["cases"]):
        lines.append("  {" + ", ".join(f"{d(k)}: {d(case[k])}" for k in ("name", "seed", "description", "nc")) + ",")
        lines.append('   "images": [')
        for ii, im in enumerate(case["images"]):
            lines.append("    " + d(im) + ("," if ii + 1 < len(case["images"]) else ""))
        lines.append("   ],")
        lines.append('   "ap": ' + d(case["ap"]) + ",")
        lines.append('   "confusion": ' + d(case["confusion"]))
        lines.append("  }" + ("," if ci + 1 < len(doc["cases"]) else ""))
    lines.append(" ],")
    lines.append(' "compute_ap": [')
    for i, c in enumerate(doc["compute_ap"]):
        lines.append("  " + d(c) + ("," if i + 1 < len(doc["compute_ap"]) else ""))
    lines.append(" ]")
    lines.append("}")
    text = "\n".join(lines)
    assert json.loads(text) == json.loads(json.dumps(doc))
    return text


def main():
    ap = argparse.ArgumentParser()
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "fixtures", "metrics_cases.json"))
    args = ap.parse_args()

    doc = {"generator": "tests/reference/make_metric_fixtures.py (numpy port of YOLOv5 v7.0 val.py process_batch, "
                        "utils/metrics.py ap_per_class / compute_ap / smooth / box_iou / ConfusionMatrix)",
           "numpy": np.__version__,
           "iouv": [float(v) for v in IOUV], "conf_thres": CONF_THRES, "iou_thres": IOU_THRES,
           "cases": [], "compute_ap": compute_ap_cases()}
    print(f"{'case':28s} {'imgs':>4s} {'preds':>5s} {'labels':>6s}  {'classes':10s} {'mP':>7s} {'mR':>7s} "
          f"{'mAP50':>8s} {'mAP':>8s}")
    for name, seed, fn, desc in CASES:
        images = fn(seed)
        res, conf, stats = evaluate_case(images)
        doc["cases"].append({"name": name, "seed": seed, "description": desc, "nc": NC,
                             "images": [{"preds": im["preds"], "labels": im["labels"], "correct": im["correct"]}
                                        for im in images],
                             "ap": res, "confusion": conf})
        npred = sum(len(im["preds"]) for im in images)
        nlab = sum(len(im["labels"]) for im in images)
        print(f"{name:28s} {len(images):4d} {npred:5d} {nlab:6d}  {str(res['classes']):10s} {res['mp']:7.4f} "
              f"{res['mr']:7.4f} {res['map50']:8.5f} {res['map']:8.5f}")
    for c in doc["compute_ap"]:
        print(f"compute_ap {c['name']:20s} n={len(c['recall']):2d} ap={c['ap']!r}")

    # every confidence of a case distinct, scores and boxes exact in float32
    for case in doc["cases"]:
        s = sorted(p[1] for im in case["images"] for p in im["preds"])
        assert all(b - a > CONF_GAP / 2 for a, b in zip(s, s[1:])), case["name"]
        for im in case["images"]:
            for v in [x for p in im["preds"] for x in p[1:]] + [x for l in im["labels"] for x in l[1:]]:
                assert float(np.float32(v)) == v

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    text = format_doc(doc)
    with open(args.out, "w") as f:
        f.write(text + "\n")
    # reload and re-evaluate from the file alone
    with open(args.out) as f:
        back = json.load(f)
    for case in back["cases"]:
        imgs = [{"preds": im["preds"], "labels": im["labels"]} for im in case["images"]]
        res, conf, _ = evaluate_case(imgs)
        assert res == case["ap"] and conf == case["confusion"], case["name"]
        assert [im["correct"] for im in imgs] == [im["correct"] for im in case["images"]]
    print(f"wrote {args.out} ({len(text) + 1} bytes), reload check ok")


if __name__ == "__main__":
    sys.exit(main())
