#!/usr/bin/env python3
"""Writes the bundled closed-loop example datasets in examples/.

Each dataset is a known discrete plant under an observer-based state-feedback
controller, u = r - F xhat, xhat+ = A xhat + B u + L (y - C xhat), with F
from a discrete LQR design and L from the dual (observer) LQR problem with
other weights (not the Kalman gain), excited by a random binary reference r,
with process noise w ~ N(0, Q) and measurement noise v ~ N(0, R):

    x+ = A x + B u + w,   y = C x + v.

Usage: python3 scripts/make_examples.py [OUTDIR]   (default: examples/ next to scripts/)
Needs numpy. The seed is fixed, so the files are reproducible.
"""

import os
import sys

import numpy as np

SEED = 20240611


def expm(M):
    """Matrix exponential by scaling and squaring with a Taylor series."""
    norm = np.linalg.norm(M, 1)
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0 else 0
    X = M / (2.0 ** s)
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 30):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def c2d_zoh(Ac, Bc, dt):
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = Ac
    M[:n, n:] = Bc
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def dare_gain(A, B, Q, R, iterations=100000):
    """Discrete LQR gain F (u = -F x) by Riccati iteration."""
    P = Q.copy()
    for _ in range(iterations):
        S = R + B.T @ P @ B
        Pn = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A) + Q
        Pn = 0.5 * (Pn + Pn.T)
        if np.linalg.norm(Pn - P) <= 1e-14 * np.linalg.norm(Pn):
            P = Pn
            break
        P = Pn
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def modal_block(radius, angle):
    c, s = radius * np.cos(angle), radius * np.sin(angle)
    return np.array([[c, -s], [s, c]])


def block_diag(*blocks):
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        out[i:i + k, i:i + k] = b
        i += k
    return out


def design(A, B, C, lqr_state=0.1, lqr_input=1.0, obs_state=1.0, obs_output=0.5):
    n, m = B.shape
    q = C.shape[0]
    F = dare_gain(A, B, C.T @ C + lqr_state * np.eye(n), lqr_input * np.eye(m))
    L = dare_gain(A.T, C.T, obs_state * np.eye(n), obs_output * np.eye(q)).T
    assert max(abs(np.linalg.eigvals(A - B @ F))) < 1.0
    assert max(abs(np.linalg.eigvals(A - L @ C))) < 1.0
    return F, L


def run(A, B, C, F, L, N, rng, amplitude, process_std, measurement_std, burn_in=500, switch=0.5):
    n, m = B.shape
    q = C.shape[0]
    x = np.zeros(n)
    xh = np.zeros(n)
    level = amplitude * np.ones(m)
    r_out, u_out, y_out = np.zeros((N, m)), np.zeros((N, m)), np.zeros((N, q))
    for s in range(burn_in + N):
        flip = rng.random(m) < switch
        level = np.where(flip, -level, level)
        r = level.copy()
        u = r - F @ xh
        y = C @ x + measurement_std * rng.standard_normal(q)
        k = s - burn_in
        if k >= 0:
            r_out[k], u_out[k], y_out[k] = r, u, y
        x = A @ x + B @ u + process_std * rng.standard_normal(n)
        xh = A @ xh + B @ u + L @ (y - C @ xh)
    return r_out, u_out, y_out


def write_csv(path, dt, r, u, y):
    m, q = r.shape[1], y.shape[1]
    header = ["t"] + ["r%d" % (i + 1) for i in range(m)] + ["u%d" % (i + 1) for i in range(m)] + \
             ["y%d" % (i + 1) for i in range(q)]
    with open(path, "w") as f:
        f.write(",".join(header) + "\n")
        for k in range(r.shape[0]):
            row = [k * dt] + list(r[k]) + list(u[k]) + list(y[k])
            f.write(",".join("%.9g" % v for v in row) + "\n")


def describe_poles(A, dt):
    lines = []
    for z in sorted(np.linalg.eigvals(A), key=lambda z: (abs(np.log(z)), z.imag)):
        s = np.log(z) / dt
        f = abs(s) / (2 * np.pi)
        zeta = -s.real / abs(s) if abs(s) > 0 else 1.0
        lines.append("  - z = %.6f %+.6fj (|z| = %.6f): %.4g Hz, damping ratio %.4g" % (z.real, z.imag, abs(z), f, zeta))
    return "\n".join(lines)


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    outdir = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "examples")
    os.makedirs(outdir, exist_ok=True)
    rng = np.random.default_rng(SEED)
    notes = []

    # 1. SISO, 4th order, two lightly damped pairs, dt = 0.01 s.
    dt = 0.01
    J = block_diag(modal_block(0.97, 0.25), modal_block(0.92, 0.9))
    T = np.array([[1.0, 0.3, -0.2, 0.1], [0.0, 1.0, 0.4, -0.3], [0.2, 0.0, 1.0, 0.5], [-0.1, 0.2, 0.0, 1.0]])
    A = T @ J @ np.linalg.inv(T)
    B = np.array([[0.5], [1.0], [-0.4], [0.8]])
    C = np.array([[1.0, -0.5, 0.7, 0.3]])
    F, L = design(A, B, C)
    r, u, y = run(A, B, C, F, L, 4000, rng, amplitude=1.0, process_std=0.02, measurement_std=0.05)
    write_csv(os.path.join(outdir, "closed_loop_siso.csv"), dt, r, u, y)
    notes.append(("closed_loop_siso.csv", "t,r1,u1,y1", 4000, dt, 4, A, B, C, F, L,
                  "a stable 4th-order plant with two lightly damped resonances", 0.02, 0.05))

    # 2. Open-loop-unstable 4th-order plant (a levitation- or pendulum-like
    #    divergence e^{11.65 t}: discrete pole 1.06 at dt = 5 ms), with a stable
    #    real pole and a lightly damped pair, in the same basis as example 1.
    #    Every mode carries a comparable share of the Hankel singular values,
    #    so the order is identifiable at this noise level.
    dt2 = 0.005
    J2 = block_diag(np.array([[1.06]]), np.array([[0.9]]), modal_block(0.96, 0.5))
    A2 = T @ J2 @ np.linalg.inv(T)
    B2 = B.copy()
    C2 = C.copy()
    F2, L2 = design(A2, B2, C2)
    r2, u2, y2 = run(A2, B2, C2, F2, L2, 4000, rng, amplitude=1.0, process_std=0.02, measurement_std=0.05)
    write_csv(os.path.join(outdir, "closed_loop_unstable.csv"), dt2, r2, u2, y2)
    notes.append(("closed_loop_unstable.csv", "t,r1,u1,y1", 4000, dt2, 4, A2, B2, C2, F2, L2,
                  "an open-loop-unstable 4th-order plant (one real pole at z = 1.06, i.e. a divergence "
                  "e^{11.65 t} as in a levitation or pendulum rig, a stable real pole and a lightly damped pair)",
                  0.02, 0.05))

    # 3. MIMO 2x2, 4th order, two coupled lightly damped modes, dt = 0.01 s.
    J3 = block_diag(modal_block(0.96, 0.3), modal_block(0.9, 0.7))
    T3 = np.array([[1.0, 0.2, 0.3, 0.0], [-0.2, 1.0, 0.0, 0.4], [0.1, 0.0, 1.0, -0.3], [0.0, -0.3, 0.2, 1.0]])
    A3 = T3 @ J3 @ np.linalg.inv(T3)
    B3 = np.array([[1.0, 0.2], [0.0, 0.8], [0.5, -0.6], [-0.3, 1.0]])
    C3 = np.array([[1.0, 0.0, 0.5, -0.2], [0.0, 1.0, -0.4, 0.6]])
    F3, L3 = design(A3, B3, C3)
    r3, u3, y3 = run(A3, B3, C3, F3, L3, 4000, rng, amplitude=1.0, process_std=0.02, measurement_std=0.05)
    write_csv(os.path.join(outdir, "closed_loop_mimo.csv"), dt, r3, u3, y3)
    notes.append(("closed_loop_mimo.csv", "t,r1,r2,u1,u2,y1,y2", 4000, dt, 4, A3, B3, C3, F3, L3,
                  "a stable 4th-order 2x2 plant with two coupled lightly damped modes", 0.02, 0.05))

    with open(os.path.join(outdir, "README.md"), "w") as f:
        f.write("# Example closed-loop datasets\n\n")
        f.write("Written by `scripts/make_examples.py` (numpy, fixed seed %d); run it again to reproduce them.\n" % SEED)
        f.write("Each is a known discrete plant `x+ = A x + B u + w, y = C x + v` under an observer-based\n"
                "state-feedback controller `u = r - F xhat, xhat+ = A xhat + B u + L (y - C xhat)`, where F is a\n"
                "discrete LQR gain (state weight C'C + 0.1 I, input weight I) and L the dual LQR observer gain\n"
                "(weights I and 0.5 I, so not the Kalman gain). The reference r is a random binary signal (+-1,\n"
                "switching with probability 0.5 per sample); w and v are white Gaussian. The recorded u is the\n"
                "applied control signal, so the feedback signal is u - r = -F xhat. Numbers are written with\n"
                "`%.9g`. 500 samples of burn-in precede the record.\n\n")
        f.write("Try: `loopid identify examples/closed_loop_siso.csv` (OCID is chosen because r is present).\n\n")
        for (name, cols, N, dtx, n, Ax, Bx, Cx, Fx, Lx, what, ws, vs) in notes:
            f.write("## `%s`\n\n" % name)
            f.write("- %s%s.\n" % (what[0].upper(), what[1:]))
            f.write("- Columns `%s`; %d samples; dt = %g s.\n" % (cols, N, dtx))
            f.write("- True order n = %d; noise standard deviations: process %g per state, measurement %g.\n" % (n, ws, vs))
            f.write("- Open-loop poles (discrete, with frequency and damping of log(z)/dt):\n%s\n" % describe_poles(Ax, dtx))
            f.write("- Closed-loop poles: max |eig(A - B F)| = %.4f, max |eig(A - L C)| = %.4f.\n" %
                    (max(abs(np.linalg.eigvals(Ax - Bx @ Fx))), max(abs(np.linalg.eigvals(Ax - Lx @ Cx)))))
            f.write("- F = %s\n" % np.array2string(Fx, precision=6, separator=", ").replace("\n", ""))
            f.write("- L = %s\n\n" % np.array2string(Lx.T, precision=6, separator=", ").replace("\n", "") + "")
        f.write("(L is listed transposed: one row per output.)\n")


if __name__ == "__main__":
    main()
