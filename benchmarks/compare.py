"""Side-by-side table of benchmark JSON lines (impl aerolite vs pytorch), as Markdown."""
import json
import sys


def load(path):
    rows = {}
    try:
        for line in open(path):
            line = line.strip()
            if line.startswith("{"):
                r = json.loads(line)
                rows[(r["name"], r["pass"])] = r
    except FileNotFoundError:
        pass
    return rows


ours, torch = load(sys.argv[1]), load(sys.argv[2])
threads = next(iter(ours.values()))["threads"] if ours else "?"
print(f"\nthreads: {threads}\n")
print("| op (shape at 640x640, batch 1) | pass | AeroLite ms | GFLOP/s | PyTorch ms | GFLOP/s | speed-up |")
print("|---|---|---:|---:|---:|---:|---:|")
for key, r in ours.items():
    t = torch.get(key)
    tm = f"{t['ms']:.2f}" if t else "-"
    tg = f"{t['gflops']:.1f}" if t else "-"
    sp = f"{t['ms'] / r['ms']:.2f}x" if t else "-"
    print(f"| {r['name']} | {r['pass']} | {r['ms']:.2f} | {r['gflops']:.1f} | {tm} | {tg} | {sp} |")
