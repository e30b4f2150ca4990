#!/usr/bin/env python3
"""Physical priors for the diagnosis on measured data (tests/test_real_diagnosis.cpp)
and the CSV files (docs/api.md format) to run them with the CLI:

    python3 tests/real/make_priors.py OUTDIR
    loopid diagnose OUTDIR/emps_id.csv --prior tests/real/emps_prior.json --validate OUTDIR/emps_val.csv

Writes the priors next to this script (emps_prior.json, tanks_prior.json,
dryer_prior.json) and the CSVs to OUTDIR. Data: data/real of the repository (README there).
"""
import json, os, sys
import numpy as np
from scipy.optimize import least_squares
from scipy.signal import cont2discrete

REAL = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), 'data', 'real')
HERE = os.path.dirname(os.path.abspath(__file__))


def write_csv(path, dt, cols):
    names = list(cols)
    n = len(cols[names[0]])
    with open(path, 'w') as f:
        f.write(','.join(['t'] + names) + '\n')
        for k in range(n):
            f.write(','.join(['%.6f' % (k * dt)] + ['%.10g' % cols[c][k] for c in names]) + '\n')


def simulate(A, B, C, dt, u):
    Ad, Bd, Cd, _, _ = cont2discrete((A, B, C, np.zeros((1, 1))), dt, 'zoh')
    x = np.zeros(A.shape[0]); y = np.zeros(len(u))
    for k in range(len(u)):
        y[k] = (Cd @ x)[0]; x = Ad @ x + Bd[:, 0] * u[k]
    return y


def model_json(A, B, C, dt):
    return {"dt": dt, "continuous": True, "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": [[0.0]]}


def main(out):
    os.makedirs(out, exist_ok=True)
    # EMPS: rigid cart M q'' + Fv q' = gtau vir (benchmark M, Fv, gtau; no
    # Coulomb friction, no offset) and the documented PD controller.
    gtau, kp, kv, dt, M, Fv = 35.15065188, 160.18, 243.45, 1e-3, 95.1089, 203.5034
    e = np.loadtxt(os.path.join(REAL, 'emps', 'emps_estimation.txt'))
    p = np.loadtxt(os.path.join(REAL, 'emps', 'emps_validation_pulses.txt'))
    write_csv(os.path.join(out, 'emps_id.csv'), dt, {'r1': e[:, 1], 'u1': e[:, 2], 'y1': e[:, 3]})
    # The pulses enter at the drive input: the same as a reference qg + 1.014 pulses/(kp kv).
    write_csv(os.path.join(out, 'emps_val.csv'), dt,
              {'r1': p[:, 1] + 1.014 * p[:, 4] / (kp * kv), 'u1': p[:, 2], 'y1': p[:, 3]})
    A = np.array([[0, 1], [0, -Fv / M]]); B = np.array([[0], [gtau / M]]); C = np.array([[1.0, 0]])
    ctrl = {"type": "state_space", "dt": dt, "A": [[0, 0], [1, 0]], "B": [[0, 1], [0, 0]],
            "C": [[0, kv / (2 * dt)]], "D": [[kp * kv, -kp * kv - kv / (2 * dt)]], "inputs": ["r1", "y1"]}
    json.dump({"model": model_json(A, B, C, dt), "controller": ctrl}, open(os.path.join(HERE, 'emps_prior.json'), 'w'),
              indent=1)

    # Cascaded tanks: two lags in series K/((t1 s+1)(t2 s+1)), least squares on
    # the deviations of the estimation record from its means.
    dt = 4.0
    c = np.loadtxt(os.path.join(REAL, 'cascaded_tanks', 'cascaded_tanks_uEst_uVal_yEst_yVal.txt'))
    ue, uv, ye, yv = c.T
    write_csv(os.path.join(out, 'tanks_id.csv'), dt, {'u1': ue, 'y1': ye})
    write_csv(os.path.join(out, 'tanks_val.csv'), dt, {'u1': uv, 'y1': yv})
    mats = lambda q: (np.array([[-1 / q[1], 0], [1 / q[2], -1 / q[2]]]), np.array([[q[0] / q[1]], [0]]),
                      np.array([[0, 1.0]]))
    r = least_squares(lambda q: simulate(*mats(q), dt, ue - ue.mean()) - (ye - ye.mean()), [2, 50, 50],
                      bounds=([0, 1, 1], [20, 2000, 2000]))
    print('tanks: K = %.7g, t1 = %.7g s, t2 = %.7g s' % tuple(r.x))
    json.dump({"model": model_json(*mats(r.x), dt)}, open(os.path.join(HERE, 'tanks_prior.json'), 'w'), indent=1)

    # Hair dryer: delay-free first-order lag K/(tau s+1), least squares on the
    # first half, data detrended with the first half's means.
    dt = 0.08
    d = np.loadtxt(os.path.join(REAL, 'hair_dryer', 'dryer.dat'))
    d = d - d[:500].mean(axis=0)
    write_csv(os.path.join(out, 'dryer_id.csv'), dt, {'u1': d[:500, 0], 'y1': d[:500, 1]})
    write_csv(os.path.join(out, 'dryer_val.csv'), dt, {'u1': d[500:, 0], 'y1': d[500:, 1]})
    mats = lambda q: (np.array([[-1 / q[1]]]), np.array([[q[0] / q[1]]]), np.array([[1.0]]))
    r = least_squares(lambda q: simulate(*mats(q), dt, d[:500, 0]) - d[:500, 1], [0.3, 0.5])
    print('dryer: K = %.7g, tau = %.7g s' % tuple(r.x))
    json.dump({"model": model_json(*mats(r.x), dt)}, open(os.path.join(HERE, 'dryer_prior.json'), 'w'), indent=1)


if __name__ == '__main__':
    main(sys.argv[1] if len(sys.argv) > 1 else '.')
