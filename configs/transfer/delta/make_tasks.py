#!/usr/bin/env python3
"""Writes the Delta carry-over tasks: variations of Experiment 4's demonstration
(configs/exp4/demo.csv), scaled about the path's centre and shifted within the workspace, in
free space (no obstacles). Deterministic: the same files every run.

    python3 configs/transfer/delta/make_tasks.py

Each task `NAME` gets `NAME.csv` (t_s, x_m, y_m, z_m, segment, as the demonstration) beside this
script. The path's centre is the midpoint of its bounding box; `scale` multiplies the offsets
from it in x, y and z, `shift_m` moves it, `time` stretches the clock (1.5: 50 % slower).
"""

import csv
import os

HERE = os.path.dirname(os.path.abspath(__file__))
DEMO = os.path.join(HERE, "..", "..", "exp4", "demo.csv")

# name: (scale, shift (x, y, z) in m, time stretch)
TASKS = {
    "train-demo": (1.0, (0.0, 0.0, 0.0), 1.0),
    "train-small": (0.6, (0.01, -0.005, 0.0), 1.0),
    "train-shifted": (0.9, (0.012, -0.012, -0.005), 1.2),
    "test-large": (1.2, (0.004, 0.0, 0.0), 1.0),
    "test-moved": (0.8, (0.018, 0.006, -0.004), 1.0),
    "test-slow": (1.0, (0.006, -0.006, 0.0), 1.4),
}


def main():
    with open(DEMO, newline="") as f:
        rows = list(csv.DictReader(f))
    axes = ("x_m", "y_m", "z_m")
    centre = [(min(float(r[a]) for r in rows) + max(float(r[a]) for r in rows)) / 2 for a in axes]
    for name, (scale, shift, stretch) in TASKS.items():
        path = os.path.join(HERE, name + ".csv")
        with open(path, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["t_s", *axes, "segment"])
            for r in rows:
                p = [centre[i] + scale * (float(r[a]) - centre[i]) + shift[i] for i, a in enumerate(axes)]
                w.writerow([f"{float(r['t_s']) * stretch:.6f}", *(f"{v:.7f}" for v in p), r["segment"]])
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
