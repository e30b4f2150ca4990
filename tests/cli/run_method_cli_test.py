#!/usr/bin/env python3
"""CLI test cases for `--method recursive` and `--method frequency`: runs the
real `loopid` binary on the files of make_data.py plus an exact FRF of the
same plant, and checks exit codes, messages and the result fields.

usage: run_method_cli_test.py LOOPID WORK_DIR CASE

The plant of good.csv (make_data.py): x+ = A x + B u, y = C x, dt = 0.01 s,
A = [[0.95, 0.2], [-0.2, 0.95]], B = [0, 0.1]^T, C = [1, 0]; poles 0.95 +- 0.2i.
"""
import cmath
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_data  # noqa: E402
from run_cli_test import Failure, check, expect  # noqa: E402

DT = 0.01
POLE = complex(0.95, 0.2)


def plant_frf(f):
    """G(z) = C (zI - A)^-1 B at z = exp(j 2 pi f dt), by the 2x2 inverse."""
    z = cmath.exp(2j * cmath.pi * f * DT)
    a11, a12, a21, a22 = z - 0.95, -0.2, 0.2, z - 0.95
    det = a11 * a22 - a12 * a21
    # (zI - A)^-1 B with B = [0, 0.1]: first component = -a12 * 0.1 / det.
    return -a12 * 0.1 / det


def write_frf(path, fmax=45.0, count=200, polar=False, extra=None):
    with open(path, "w") as out:
        out.write("# exact FRF of the make_data.py plant, dt = 0.01 s\n")
        out.write("f,G11_mag_db,G11_phase_deg\n" if polar else "f,G11_re,G11_im\n")
        for k in range(count):
            f = 0.1 + (fmax - 0.1) * k / (count - 1)
            g = plant_frf(f)
            if polar:
                out.write("%.12g,%.12g,%.12g\n" % (f, 20 * cmath.log10(abs(g)).real, cmath.phase(g) * 180 / cmath.pi))
            else:
                out.write("%.12g,%.12g,%.12g\n" % (f, g.real, g.imag))
        if extra:
            out.write(extra)


def poles_of(r):
    return sorted((complex(m["eigenvalue"][0], m["eigenvalue"][1]) for m in r["modes"]), key=lambda z: (z.real, z.imag))


def check_poles(r, tol):
    got = poles_of(r)
    check(len(got) == 2, "expected 2 modes, got %r" % got)
    want = sorted([POLE, POLE.conjugate()], key=lambda z: (z.real, z.imag))
    for a, b in zip(got, want):
        check(abs(a - b) < tol, "poles %r, expected %r within %g" % (got, want, tol))


def load(path):
    with open(path) as f:
        return json.load(f)


def main():
    loopid, work, case = os.path.abspath(sys.argv[1]), sys.argv[2], sys.argv[3]
    os.makedirs(work, exist_ok=True)
    make_data.main(work)
    os.chdir(work)

    if case == "recursive_good":
        expect(loopid, 0, "identify", "good.csv", "--method", "recursive", "--out", "rec.json",
               stdout_has=("recursive", "observability indices [2]", "alpha poles", "innovation variance",
                          "parameter change: none", "regression  ", "regressors per output"))
        r = load("rec.json")
        check(r["method"] == "recursive", "method %r" % r["method"])
        check(r["arx"] is None and r["markov_order"] is None, "no ARX facts for method recursive")
        x = r["recursive"]
        check(x["regressors"] == [5] and x["batch_rank"] == [5], "regressors %r, rank %r" % (x["regressors"], x["batch_rank"]))
        check(x["rows"] + x["transient_samples"] == r["data"]["identification"]["samples"], "rows %r" % x["rows"])
        check("Kalman filter" in x["solver"] and len(x["offset"]) == 1, "solver %r, offset %r" % (x["solver"], x["offset"]))
        check(x["observability_indices"] == [2], "indices %r" % x["observability_indices"])
        check(len(x["alpha"]) == 3 and x["alpha"][0] == 1.0, "alpha %r (monic, degree 2)" % x["alpha"])
        check(0 < len(x["t"]) <= 2000, "trajectory has %d points" % len(x["t"]))
        check(len(x["theta"]) == len(x["parameter_names"]) == 5, "theta rows %d, names %r"
              % (len(x["theta"]), x["parameter_names"]))
        check(all(len(row) == len(x["t"]) for row in x["theta"]), "theta rows not aligned with t")
        check(len(x["innovation_variance"]) == 1 and x["innovation_variance"][0] > 0, "innovation variance")
        check(x["memory_samples"] == 105.0, "default memory N/20 of 2100 samples, got %r" % x["memory_samples"])
        check(r["model"]["order"] == 2, "order %r" % r["model"]["order"])
        # 1e-3 output noise on a closed loop: poles within 0.01.
        check_poles(r, 0.01)
        check(r["validation"]["fit_percent"][0] > 90, "fit %r" % r["validation"]["fit_percent"])
    elif case == "recursive_options":
        expect(loopid, 0, "identify", "good.csv", "--method", "recursive", "--observability-indices", "2",
               "--alpha-poles", "0.5,0.4", "--memory", "inf", "--model-from", "recursive", "--quiet",
               "--out", "rec2.json")
        x = load("rec2.json")["recursive"]
        check(x["alpha_poles"] == [0.5, 0.4], "alpha poles %r" % x["alpha_poles"])
        check(x["alpha_rule"] == "given" and x["observability_indices_rule"] == "given", "rules")
        check(x["memory_samples"] == "inf", "memory %r" % x["memory_samples"])
        check(all(q == 0 for q in x["Q_diagonal"][0]), "Q must be zero with memory inf")
        check(x["model_from"].startswith("final"), "model_from %r" % x["model_from"])
    elif case == "recursive_bad":
        expect(loopid, 2, "identify", "good.csv", "--method", "recursive", "--alpha-poles", "1.5,0",
               stderr_has=("--recursive.alpha-poles[0]", "(-1, 1)"))
        expect(loopid, 2, "identify", "good.csv", "--method", "recursive", "--observability-indices", "0",
               stderr_has=("observability-indices",))
        expect(loopid, 2, "identify", "good.csv", "--method", "okid", "--memory", "10",
               stderr_has=("only with method recursive",))
    elif case == "frequency_frf":
        write_frf("frf.csv")
        expect(loopid, 0, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--order", "2",
               "--out", "f.json", stdout_has=("frequency-response data", "FRF fit", "G11", "degree p", "MFD fit"))
        r = load("f.json")
        check(r["method"] == "frequency", "method")
        check(r["arx"] is None and r["markov_order"] is None, "no ARX facts for method frequency")
        x = r["frequency"]
        check(x["degree"] >= 1 and x["degree_rule"].startswith("matrix-fraction degree p of the "), "degree %r" % x)
        check(x["unknowns"] >= 1 and x["rows"] >= 400 and 1 <= x["rank"], "fit facts")
        check(len(x["f"]) == 200 and x["welch"] is None, "200 data frequencies, no Welch")
        check(x["fit_percent"][0] > 99.999, "FRF fit %r" % x["fit_percent"])
        check(len(x["measured"]["re"]) == 1 and len(x["fitted"]["im"][0]) == 200, "FRF traces")
        # The report of FRF data (no validation data): unit steps, the FRF
        # data with its fit on the Bode plots, the residual tests said absent.
        expect(loopid, 0, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--order", "2",
               "--report", "f.html", "--quiet")
        html = open("f.html", encoding="utf-8").read()
        check("<script" not in html and "Unit step response" in html and "FRF data (fit 100.00 %)" in html,
              "FRF report")
        check("No validation residuals" in html and "no finite data" not in html, "FRF report without validation")
        # Exact FRF (12 significant digits in the file): poles to 1e-6.
        check_poles(r, 1e-6)
        check(r["model"]["dt"] == 0.01, "model dt")
        # The same in magnitude/phase form.
        write_frf("frf_polar.csv", polar=True)
        expect(loopid, 0, "identify", "frf_polar.csv", "--method", "frequency", "--dt", "0.01", "--quiet",
               "--out", "fp.json")
        check_poles(load("fp.json"), 1e-6)
        # With a time-domain validation file: validated by simulation.
        expect(loopid, 0, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--order", "2",
               "--validate", "step.csv", "--quiet", "--out", "fv.json")
        v = load("fv.json")["validation"]
        check(v["fit_percent"][0] > 90, "validation fit %r" % v["fit_percent"])
    elif case == "frequency_time":
        expect(loopid, 0, "identify", "good.csv", "--method", "frequency", "--order", "2", "--out", "ft.json",
               stdout_has=("Welch hann window",))
        r = load("ft.json")
        w = r["frequency"]["welch"]
        # 2100 identification samples: segments of 256 (largest 2^k <= N/8), resolution 100/256 Hz.
        check(w["segment_length"] == 256 and abs(w["resolution_hz"] - 100 / 256) < 1e-12, "welch %r" % w)
        check("reference" in w["estimator"], "closed-loop data must use the reference: %r" % w["estimator"])
        check_poles(r, 0.02)
        check(r["validation"]["fit_percent"][0] > 80, "fit %r" % r["validation"]["fit_percent"])
    elif case == "frequency_bad":
        write_frf("frf.csv")
        expect(loopid, 2, "identify", "frf.csv", "--method", "frequency", stderr_has=("--dt", "required"))
        # Nyquist of dt = 0.02 is 25 Hz: the first frequency above it is named with its line.
        expect(loopid, 2, "identify", "frf.csv", "--method", "frequency", "--dt", "0.02",
               stderr_has=("frf.csv:", "Nyquist"))
        write_frf("frf_bad.csv", count=5, extra="50.0,abc,0.1\n")
        expect(loopid, 2, "identify", "frf_bad.csv", "--method", "frequency", "--dt", "0.001",
               stderr_has=("frf_bad.csv:8:2",))
        expect(loopid, 2, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--holdout", "0.3",
               stderr_has=("holdout",))
    elif case == "frequency_degree":
        write_frf("frf.csv")
        out, _ = expect(loopid, 0, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--degree", "2",
                        "--form", "lmfd", "--out", "d.json", stdout_has=("degree p    2 (matrix-fraction degree p of the lmfd: given)",))
        check("ARX" not in out and "markov p" not in out, "ARX lines printed for method frequency:\n" + out)
        r = load("d.json")
        # SISO LMFD, p = 2: 2 + 3 unknowns, 2 x 200 real equations.
        check(r["frequency"]["degree"] == 2 and r["frequency"]["unknowns"] == 5 and r["frequency"]["rows"] == 400,
              "frequency facts %r" % {k: r["frequency"][k] for k in ("degree", "unknowns", "rows")})
        check(r["spec"]["frequency"]["degree"] == 2 and r["spec"]["markov_order"] is None, "spec %r" % r["spec"])
        check_poles(r, 1e-6)
        # The older spelling gives the same model.
        expect(loopid, 0, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--markov-order", "2",
               "--form", "lmfd", "--quiet", "--out", "m.json")
        check(load("m.json")["model"] == r["model"], "--markov-order 2 differs from --degree 2")
        expect(loopid, 0, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--markov-order", "2",
               "--degree", "2", "--form", "lmfd", "--quiet", "--out", "b.json")
        # Both given and different: exit 2 naming both.
        expect(loopid, 2, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--markov-order", "3",
               "--degree", "2", stderr_has=("frequency.degree = 2", "markov_order = 3"))
        expect(loopid, 2, "identify", "frf.csv", "--method", "frequency", "--dt", "0.01", "--degree", "0",
               stderr_has=("degree",))
        expect(loopid, 2, "identify", "good.csv", "--method", "okid", "--degree", "2",
               stderr_has=("only with method frequency",))
    else:
        raise Failure("unknown case %s" % case)


if __name__ == "__main__":
    try:
        main()
    except Failure as e:
        print("FAIL: %s" % e)
        sys.exit(1)
    print("ok")
