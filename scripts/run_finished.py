#!/usr/bin/python3
"""Exit 0 when the aerolite-train run folder RUN finished its schedule: weights/best.safetensors exists and the
last epoch in results.json is hyp.json's epochs (an interrupted run has a best.safetensors after its first epoch).

    python3 scripts/run_finished.py RUN        (used by ablate.sh and sim2real.sh to skip or resume a run)
"""
import json
import os
import sys


def finished(run):
    try:
        epochs = json.load(open(os.path.join(run, "results.json")))["epochs"]
        total = json.load(open(os.path.join(run, "hyp.json")))["epochs"]
    except (OSError, ValueError, KeyError):
        return False
    return os.path.isfile(os.path.join(run, "weights", "best.safetensors")) and bool(epochs) and epochs[-1]["epoch"] == total


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__)
        sys.exit(2)
    sys.exit(0 if finished(sys.argv[1]) else 1)
