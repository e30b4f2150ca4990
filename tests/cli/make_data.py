#!/usr/bin/env python3
"""Writes the CSV files the loopid CLI tests run on (standard library only).

good.csv: a closed-loop experiment. Plant (discrete, dt = 0.01 s): a lightly
damped second-order mode, poles 0.95 ± 0.2i (|z| = 0.971, 3.3 Hz),
    x+ = A x + B u,  y = C x + e,
under proportional feedback u = r - 0.3 y with a random binary reference r
and small output noise (std 1e-3). Seeded, so the files are reproducible.
offset.csv: the same with a sensor bias of 0.5 added to y (a hidden output
offset for the diagnosis). Also writes the bad files used by the exit-code tests.
"""
import math
import os
import random
import sys


def closed_loop(n, seed, noise=1e-3, sensor_bias=0.0):
    rng = random.Random(seed)
    a11, a12, a21, a22 = 0.95, 0.2, -0.2, 0.95
    b1, b2 = 0.0, 0.1
    x1 = x2 = 0.0
    rows = []
    r = 1.0
    for k in range(n):
        if k % 7 == 0:
            r = rng.choice((-1.0, 1.0))
        y = x1 + rng.gauss(0.0, noise) + sensor_bias
        u = r - 0.3 * y
        rows.append((k * 0.01, r, u, y))
        x1, x2 = a11 * x1 + a12 * x2 + b1 * u, a21 * x1 + a22 * x2 + b2 * u
    return rows


def write(path, header, rows, fmt="%.10g"):
    with open(path, "w", newline="") as f:
        f.write(",".join(header) + "\n")
        for row in rows:
            f.write(",".join(fmt % v if isinstance(v, float) else str(v) for v in row) + "\n")


def main(out_dir):
    os.makedirs(out_dir, exist_ok=True)
    rows = closed_loop(3000, 1)
    write(os.path.join(out_dir, "good.csv"), ["t", "r1", "u1", "y1"], rows)
    write(os.path.join(out_dir, "step.csv"), ["t", "r1", "u1", "y1"], closed_loop(1000, 2))
    # Ragged: data line 17 (file line 18, after the header) loses a field.
    bad = [list(r) for r in rows[:100]]
    with open(os.path.join(out_dir, "ragged.csv"), "w") as f:
        f.write("t,r1,u1,y1\n")
        for i, r in enumerate(bad):
            cells = ["%.10g" % v for v in r]
            if i == 16:
                cells = cells[:3]
            f.write(",".join(cells) + "\n")
    # Non-numeric cell at file line 6, column 4.
    with open(os.path.join(out_dir, "nonnumeric.csv"), "w") as f:
        f.write("t,r1,u1,y1\n")
        for i, r in enumerate(rows[:100]):
            cells = ["%.10g" % v for v in r]
            if i == 4:
                cells[3] = "abc"
            f.write(",".join(cells) + "\n")
    # Constant input: no excitation.
    with open(os.path.join(out_dir, "constant.csv"), "w") as f:
        f.write("t,u1,y1\n")
        for k in range(200):
            f.write("%g,1.5,%g\n" % (k * 0.01, math.sin(k * 0.1)))
    # offset.csv: the same rig with a sensor bias of 0.5 on y1 (the controller
    # sees it too), for `loopid diagnose --prior plant.json`.
    write(os.path.join(out_dir, "offset.csv"), ["t", "r1", "u1", "y1"], closed_loop(3000, 3, sensor_bias=0.5))
    # Model for `loopid simulate`: the open-loop plant above.
    with open(os.path.join(out_dir, "plant.json"), "w") as f:
        f.write('{"dt": 0.01, "A": [[0.95, 0.2], [-0.2, 0.95]], "B": [[0.0], [0.1]],'
                ' "C": [[1.0, 0.0]], "D": [[0.0]]}\n')
    with open(os.path.join(out_dir, "input.csv"), "w") as f:
        f.write("t,u1\n")
        for k in range(50):
            f.write("%g,%g\n" % (k * 0.01, 1.0 if k > 0 else 0.0))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
