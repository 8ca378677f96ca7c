#!/usr/bin/python3
"""Markdown tables of the whole-model benchmark (benchmarks/run_model.sh) from its JSON lines file.

    /usr/bin/python3 benchmarks/compare_model.py RESULTS.jsonl

Standard library only (works without torch). Lines it reads, one JSON object each:
  {"impl":"aerolite"|"pytorch"|"onnxruntime","task":"infer"|"train",...}   a run (aerolite-bench's keys)
  {"task":"peak","gflops":...,"threads":T,...}                              measured FMA peak (aerolite-bench peak)
  {"section":"scaling",...}                                                 a run of run_model.sh --scaling
  {"section":"int8","impl":"aerolite"|"onnxruntime",...}                    an int8 run (the int8 table)
  {"section":"int8-deform","impl":"aerolite",...}                           an --int8-deform file's run (no QDQ peer)
  {"section":"replicas","impl":"aerolite","task":"train",...}               a training step as replicas (their table)
  {"note":"..."}                                                            printed under the tables
  {"machine":"..."}                                                         printed above them
Ratios are AeroLite speed / peer speed (= peer ms per image / AeroLite ms per image), next to the goals of
the speed issue: inference >= 4x PyTorch and >= 1.5x ONNX Runtime, training >= 4x PyTorch, peak RSS <=
PyTorch's. "% peak" = conv_gflop_per_iter / (ms / 1000) / peak GFLOP/s, when aerolite-bench reports both.
The int8 table: AeroLite's int8 file (aerolite-quantize) against ONNX Runtime float32, ONNX Runtime on the same
model as QDQ (aerolite-export --int8), PyTorch float32 and AeroLite float32 of the same run, next to the int8
issue's goals (>= 2.5x ORT float32, >= 1.3x ORT int8, >= 10x PyTorch).
"""
import json
import sys

GOALS = {"infer": {"pytorch": 4.0, "onnxruntime": 1.5}, "train": {"pytorch": 4.0}}
# AeroLite int8 against (peer impl, the peer's section): float runs have none
INT8_PEERS = [("ORT float32", "onnxruntime", None, 2.5), ("ORT int8 (QDQ)", "onnxruntime", "int8", 1.3),
              ("PyTorch float32", "pytorch", None, 10.0), ("AeroLite float32", "aerolite", None, None)]
PEER_NAMES = {"pytorch": "PyTorch", "onnxruntime": "ORT"}


def load(path):
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line.startswith("{"):
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                print(f"compare_model.py: {path}:{n}: not JSON ({e}), skipped", file=sys.stderr)
    return rows


def fmt(v, nd=1, unit=""):
    return "-" if v is None else f"{v:.{nd}f}{unit}"


def ms_per_img(r):
    return r["ms_per_iter"] / r["batch"]


def verdict(verdicts):
    """The goals cell: verdicts are (goal name, met) pairs."""
    if not verdicts:
        return "- (no peer)"
    if all(ok for _, ok in verdicts):
        return "met"
    return "NOT met: " + ", ".join(n for n, ok in verdicts if not ok)


def main_table(rows, peaks):
    runs = [r for r in rows if "impl" in r and r.get("task") in ("infer", "train") and not r.get("section")]
    keys = []
    for r in runs:
        k = (r["task"], r["imgsz"], r["batch"], r["threads"])
        if k not in keys:
            keys.append(k)
    if not keys:
        print("(no runs)")
        return
    print("| task | input | threads | AeroLite ms | img/s | peak RSS MB | % FMA peak | PyTorch ms | img/s | RSS MB "
          "| ORT ms | img/s | RSS MB | AeroLite / PyTorch speed (goal) | AeroLite / ORT speed (goal) "
          "| AeroLite / PyTorch RSS (goal) | goals |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|---|")
    shortfalls = []
    for task, imgsz, batch, threads in keys:
        by = {r["impl"]: r for r in runs if (r["task"], r["imgsz"], r["batch"], r["threads"]) == (task, imgsz, batch, threads)}
        ours, pt, ort = by.get("aerolite"), by.get("pytorch"), by.get("onnxruntime")
        cells = [task, f"{imgsz}x{imgsz}, batch {batch}", str(threads)]
        for r in (ours, pt):
            cells += [fmt(r and r["ms_per_iter"]), fmt(r and r["img_per_s"], 2), fmt(r and r.get("peak_rss_mb"), 0)]
            if r is ours:
                pct = None
                peak = peaks.get(threads)
                if ours and peak and ours.get("conv_gflop_per_iter"):
                    pct = 100.0 * ours["conv_gflop_per_iter"] / (ours["ms_per_iter"] / 1e3) / peak
                cells.append(fmt(pct, 1, " %"))
        cells += [fmt(ort and ort["ms_per_iter"]), fmt(ort and ort["img_per_s"], 2), fmt(ort and ort.get("peak_rss_mb"), 0)]
        verdicts = []
        for impl, peer in (("pytorch", pt), ("onnxruntime", ort)):
            goal = GOALS.get(task, {}).get(impl)
            if ours and peer:
                ratio = ms_per_img(peer) / ms_per_img(ours)
                g = f" (>= {goal:g}x)" if goal else ""
                cells.append(f"{ratio:.2f}x{g}")
                if goal:
                    verdicts.append((f"{PEER_NAMES[impl]} speed", ratio >= goal))
            else:
                cells.append("-" if goal is None else f"- (>= {goal:g}x)")
        if ours and pt and ours.get("peak_rss_mb") and pt.get("peak_rss_mb"):
            rr = ours["peak_rss_mb"] / pt["peak_rss_mb"]
            cells.append(f"{rr:.2f}x (<= 1x)")
            verdicts.append(("RSS", rr <= 1.0))
        else:
            cells.append("-")
        cells.append(verdict(verdicts))
        print("| " + " | ".join(cells) + " |")
        # what meeting each speed goal would take, in this run's terms
        for impl, peer in (("pytorch", pt), ("onnxruntime", ort)):
            goal = GOALS.get(task, {}).get(impl)
            if goal and ours and peer and ms_per_img(peer) / ms_per_img(ours) < goal:
                shortfalls.append(f"- {task} {imgsz}x{imgsz} batch {batch}: >= {goal:g}x {PEER_NAMES[impl]} needs AeroLite at "
                                  f"<= {ms_per_img(peer) / goal:.1f} ms per image; it took {ms_per_img(ours):.1f} "
                                  f"({ms_per_img(ours) / (ms_per_img(peer) / goal):.2f}x too long)")
    if shortfalls:
        print("\nSpeed goals not met in this run:\n")
        print("\n".join(shortfalls))


def replicas_table(rows):
    """The training step as replicas (aerolite-bench train --replicas R: R models of threads/R threads each,
    their gradients summed), against the one-model step and PyTorch of the same run."""
    reps = [r for r in rows if r.get("impl") == "aerolite" and r.get("task") == "train" and r.get("section") == "replicas"]
    if not reps:
        return
    print("\nTraining as replicas (aerolite-train --replicas R: R model copies of threads/R threads, gradients summed):\n")
    print("| input | threads | replicas | ms | img/s | peak RSS MB | / one model (same threads) | / PyTorch |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in reps:
        same = lambda q: (q.get("task"), q["imgsz"], q["batch"], q["threads"]) == ("train", r["imgsz"], r["batch"], r["threads"])
        one = next((q for q in rows if q.get("impl") == "aerolite" and not q.get("section") and same(q)), None)
        pt = next((q for q in rows if q.get("impl") == "pytorch" and not q.get("section") and same(q)), None)
        cells = [f"{r['imgsz']}x{r['imgsz']}, batch {r['batch']}", str(r["threads"]), str(r.get("replicas", "?")),
                 fmt(r["ms_per_iter"]), fmt(r["img_per_s"], 2), fmt(r.get("peak_rss_mb"), 0)]
        for peer in (one, pt):
            cells.append(f"{ms_per_img(peer) / ms_per_img(r):.2f}x" if peer else "-")
        print("| " + " | ".join(cells) + " |")


def int8_table(rows):
    runs = [r for r in rows if "impl" in r and r.get("task") == "infer" and r.get("section") in (None, "int8", "int8-deform")]
    ours_runs = [r for r in runs if r["impl"] == "aerolite" and r.get("section") in ("int8", "int8-deform")]
    if not ours_runs:
        return
    print("\nInt8 (AeroLite's int8 file from aerolite-quantize; ONNX Runtime int8 = the same model as QDQ, aerolite-export --int8):\n")
    print("| input | threads | file | int8 convs | AeroLite int8 ms | peak RSS MB | "
          + " | ".join(f"{n} ms | AeroLite int8 / {n} (goal)" for n, _, _, _ in INT8_PEERS) + " | goals |")
    print("|---|---:|---|---:|---:|---:|" + "---:|---|" * len(INT8_PEERS) + "---|")
    for ours in ours_runs:
        key = (ours["imgsz"], ours["batch"], ours["threads"])
        deform = ours.get("section") == "int8-deform"
        cells = [f"{ours['imgsz']}x{ours['imgsz']}, batch {ours['batch']}", str(ours["threads"]),
                 "--int8-deform" if deform else "default", fmt(ours.get("int8_convs"), 0), fmt(ours["ms_per_iter"]),
                 fmt(ours.get("peak_rss_mb"), 0)]
        verdicts = []
        for name, impl, section, goal in INT8_PEERS:
            # ONNX Runtime's QDQ file is the default file's model: an --int8-deform file has no ONNX form
            peer = None if deform and section == "int8" else next(
                (r for r in runs if r["impl"] == impl and r.get("section") == section
                 and (r["imgsz"], r["batch"], r["threads"]) == key), None)
            g = f" (>= {goal:g}x)" if goal else ""
            if peer:
                ratio = ms_per_img(peer) / ms_per_img(ours)
                cells += [fmt(peer["ms_per_iter"]), f"{ratio:.2f}x{g}"]
                if goal:
                    verdicts.append((name, ratio >= goal))
            else:
                cells += ["-", f"-{g}"]
        cells.append(verdict(verdicts))
        print("| " + " | ".join(cells) + " |")


def scaling_table(rows, peaks):
    runs = [r for r in rows if r.get("section") == "scaling" and "ms_per_iter" in r]
    if not runs:
        return
    threads = sorted({r["threads"] for r in runs})
    shapes = []
    for r in runs:
        k = (r["task"], r["imgsz"], r["batch"])
        if k not in shapes:
            shapes.append(k)
    print("\nAeroLite scaling (time per image):\n")
    hdr = ["task", "input"] + [f"{t} thr ms/img" for t in threads] + [f"{t} thr img/s" for t in threads]
    if len(threads) >= 2:
        hdr.append(f"speed-up {threads[0]} -> {threads[-1]} threads")
    if any(r.get("conv_gflop_per_iter") for r in runs) and peaks:
        hdr += [f"% FMA peak ({t} thr)" for t in threads]
    print("| " + " | ".join(hdr) + " |")
    print("|---|---|" + "---:|" * (len(hdr) - 2))
    for task, imgsz, batch in shapes:
        by = {r["threads"]: r for r in runs if (r["task"], r["imgsz"], r["batch"]) == (task, imgsz, batch)}
        cells = [task, f"{imgsz}x{imgsz}, batch {batch}"]
        cells += [fmt(by[t] and ms_per_img(by[t]), 1) if t in by else "-" for t in threads]
        cells += [fmt(by[t]["img_per_s"], 2) if t in by else "-" for t in threads]
        if len(threads) >= 2:
            a, b = by.get(threads[0]), by.get(threads[-1])
            cells.append(f"{a['ms_per_iter'] / b['ms_per_iter']:.2f}x" if a and b else "-")
        if any(r.get("conv_gflop_per_iter") for r in runs) and peaks:
            for t in threads:
                r, p = by.get(t), peaks.get(t)
                cells.append(fmt(100.0 * r["conv_gflop_per_iter"] / (r["ms_per_iter"] / 1e3) / p, 1, " %")
                             if r and p and r.get("conv_gflop_per_iter") else "-")
        print("| " + " | ".join(cells) + " |")


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    rows = load(sys.argv[1])
    for r in rows:
        if "machine" in r:
            print(r["machine"])
    peaks = {r["threads"]: r["gflops"] for r in rows if r.get("task") == "peak" and r.get("gflops")}
    print()
    if any("impl" in r and r.get("section") != "scaling" for r in rows):
        main_table(rows, peaks)
        int8_table(rows)
        replicas_table(rows)
    scaling_table(rows, peaks)
    if peaks:
        desc = ", ".join(f"{g:.1f} GFLOP/s on {t} thread{'s' if t != 1 else ''}" for t, g in sorted(peaks.items()))
        isa = next((r.get("isa") for r in rows if r.get("task") == "peak" and r.get("isa")), None)
        print(f"\nMeasured FP32 FMA peak (aerolite-bench peak{', ' + isa if isa else ''}): {desc}. "
              "% FMA peak counts the convolution work only (conv_gflop_per_iter; training = 3x forward).")
    else:
        print("\n(no FMA peak: this aerolite-bench has no `peak` task)")
    for r in rows:
        if r.get("impl") == "pytorch" and r.get("section") != "scaling":
            what = f"- PyTorch {r.get('torch', '')} {r['task']} {r['imgsz']}x{r['imgsz']} batch {r['batch']}: BLAS {r.get('blas', '?')}"
            if r["task"] == "infer":
                modes = ", ".join(f"{m} {r[m + '_ms']:.1f} ms" for m in ("eager", "frozen") if m + "_ms" in r)
                err = f"; frozen not usable: {r['frozen_error']}" if r.get("frozen_error") else ""
                what += (f"; the {r.get('mode', '?')} model is reported ({modes}{err}; frozen = torch.jit.trace + "
                         "freeze + optimize_for_inference)")
            print(what)
    notes = [r["note"] for r in rows if "note" in r]
    for n in notes:
        print(f"- {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
