"""Seeded closed-loop test data for the service tests.

Plant (second order, stable): y(k) = 1.5 y(k-1) - 0.7 y(k-2) + u(k-1) + 0.5 u(k-2) + e(k)
Controller: u(k) = r(k) - 0.2 y(k), with r a random binary reference held a few samples.
"""

import random


def closed_loop_rows(samples=600, dt=0.01, seed=1, noise=0.01, hold=5):
    rng = random.Random(seed)
    y1 = y2 = 0.0
    u1 = u2 = 0.0
    r = 0.0
    rows = []
    for k in range(samples):
        if k % hold == 0:
            r = rng.choice((-1.0, 1.0))
        y = 1.5 * y1 - 0.7 * y2 + u1 + 0.5 * u2 + rng.gauss(0.0, noise)
        u = r - 0.2 * y
        rows.append((k * dt, r, u, y))
        y2, y1 = y1, y
        u2, u1 = u1, u
    return rows


def closed_loop_csv(samples=600, dt=0.01, seed=1, noise=0.01, hold=5):
    lines = ["t,r1,u1,y1"]
    for t, r, u, y in closed_loop_rows(samples, dt, seed, noise, hold):
        lines.append("%.6f,%.10g,%.10g,%.10g" % (t, r, u, y))
    return "\n".join(lines) + "\n"


def closed_loop_signals(samples=600, dt=0.01, seed=1, noise=0.01, hold=5):
    rows = closed_loop_rows(samples, dt, seed, noise, hold)
    return {"dt": dt, "signals": {"r1": [r[1] for r in rows], "u1": [r[2] for r in rows], "y1": [r[3] for r in rows]}}


if __name__ == "__main__":
    import sys
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 600
    sys.stdout.write(closed_loop_csv(n))
