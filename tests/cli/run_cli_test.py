#!/usr/bin/env python3
"""One CLI test case: runs the real `loopid` binary on generated files and
checks its exit code, messages and outputs.

usage: run_cli_test.py LOOPID WORK_DIR CASE
"""
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_data  # noqa: E402

REQUIRED_RESULT_FIELDS = ["method", "model", "hankel_singular_values", "order_selection", "modes",
                          "markov_parameters", "validation", "diagnosis", "timings_ms"]
REQUIRED_VALIDATION_FIELDS = ["fit_percent", "prediction_fit_percent", "simulation", "input_fit_percent",
                              "x0", "step_response", "residuals"]


class Failure(Exception):
    pass


def check(cond, message):
    if not cond:
        raise Failure(message)


def run(loopid, *args):
    p = subprocess.run([loopid] + list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                       universal_newlines=True, timeout=300)
    return p.returncode, p.stdout, p.stderr


def expect(loopid, code, *args, stderr_has=(), stdout_has=()):
    rc, out, err = run(loopid, *args)
    context = "loopid %s\n--- exit %d\n--- stdout\n%s--- stderr\n%s" % (" ".join(args), rc, out, err)
    check(rc == code, "expected exit %d\n%s" % (code, context))
    for s in stderr_has:
        check(s in err, "stderr lacks %r\n%s" % (s, context))
    for s in stdout_has:
        check(s in out, "stdout lacks %r\n%s" % (s, context))
    return out, err


def check_result(path):
    with open(path) as f:
        r = json.load(f)
    for k in REQUIRED_RESULT_FIELDS:
        check(k in r, "result lacks %s" % k)
    for k in ["dt", "order", "A", "B", "C", "D", "K", "F"]:
        check(k in r["model"], "result.model lacks %s" % k)
    for k in REQUIRED_VALIDATION_FIELDS:
        check(k in r["validation"], "result.validation lacks %s" % k)
    for k in ["whiteness_p_value", "independence_p_value", "autocorrelation", "cross_correlation", "confidence_95"]:
        check(k in r["validation"]["residuals"], "residuals lack %s" % k)
    for k in ["system", "kalman", "controller"]:
        check(k in r["markov_parameters"], "markov_parameters lack %s" % k)
    check("total" in r["timings_ms"], "timings_ms lacks total")
    n = r["model"]["order"]
    check(len(r["model"]["A"]) == n and len(r["modes"]) == n, "order %d inconsistent with A/modes" % n)
    check(r["model"]["dt"] == 0.01, "model dt %r != 0.01" % r["model"]["dt"])
    return r


def main():
    loopid, work, case = os.path.abspath(sys.argv[1]), sys.argv[2], sys.argv[3]
    os.makedirs(work, exist_ok=True)
    make_data.main(work)
    os.chdir(work)

    if case == "identify_good":
        out, _ = expect(loopid, 0, "identify", "good.csv", "--out", "result.json",
                        stdout_has=("method", "order", "HSV", "fit", "residuals", "timings"))
        r = check_result("result.json")
        check(r["method"] == "ocid", "auto method on r/u/y data should be ocid, got %s" % r["method"])
        check(r["model"]["F"] is not None, "OCID result has no F")
        check(r["validation"]["fit_percent"][0] > 80, "fit %r <= 80 %%" % r["validation"]["fit_percent"])
        check(r["data"]["identification"]["samples"] == 2100, "holdout 0.3 of 3000 should leave 2100")
        check(len(r["validation"]["step_response"]["t"]) == 900, "step_response.t has the 900 validation samples")
        # The summary lists a complex pair as one mode: one line per eigenvalue
        # with Im >= 0, the pair written re +/- im i (the JSON keeps both).
        lines = out.splitlines()
        start = next(i for i, l in enumerate(lines) if l.lstrip().startswith("modes"))
        rows = []
        for l in lines[start + 1:]:
            if not l.startswith("              ") or not l.strip():
                break
            rows.append(l)
        pairs = sum(1 for m in r["modes"] if m["eigenvalue"][1] > 0)
        reals = sum(1 for m in r["modes"] if m["eigenvalue"][1] == 0)
        check(len(rows) == pairs + reals, "summary mode rows %r, expected %d pairs + %d real" % (rows, pairs, reals))
        check(sum("+/-" in l for l in rows) == pairs, "each pair printed as re +/- im i: %r" % rows)
    elif case == "identify_options":
        expect(loopid, 0, "identify", "good.csv", "--method", "okid", "--order", "2", "--markov-order", "20",
               "--validate", "step.csv", "--simulation", "open_loop", "--quiet", "--out", "r2.json")
        r = check_result("r2.json")
        check(r["method"] == "okid", "method okid not honoured")
        check(r["model"]["order"] == 2, "order 2 not honoured")
        check(r["markov_order"]["p"] == 20, "markov order 20 not honoured")
        check(r["model"]["F"] is None, "OKID result must not have F")
        check(r["data"]["validation"]["samples"] == 1000, "--validate step.csv (1000 samples) not used")
        check(r["validation"]["simulation"] == "open_loop", "simulation open_loop not honoured")
        # The plant has poles 0.95 +- 0.2i; with order 2 they are identified.
        poles = sorted((m["eigenvalue"][0], m["eigenvalue"][1]) for m in r["modes"])
        check(all(abs(re - 0.95) < 0.01 and abs(abs(im) - 0.2) < 0.01 for re, im in poles), "poles %r" % poles)
    elif case == "stdin_and_env":
        # The same data mapped from a file, read from standard input ('-'), and
        # with the huge-page re-execution turned off give the same model.
        expect(loopid, 0, "identify", "good.csv", "--quiet", "--out", "from_file.json")
        with open("good.csv") as f:
            p = subprocess.run([loopid, "identify", "-", "--quiet", "--out", "from_stdin.json"], stdin=f,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True, timeout=300)
        check(p.returncode == 0, "identify - (stdin) exit %d: %s" % (p.returncode, p.stderr))
        env = dict(os.environ, LOOPID_HUGE_PAGES="0")
        p = subprocess.run([loopid, "identify", "good.csv", "--quiet", "--out", "no_huge_pages.json"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, universal_newlines=True, timeout=300)
        check(p.returncode == 0, "LOOPID_HUGE_PAGES=0 exit %d: %s" % (p.returncode, p.stderr))
        models = []
        for name in ("from_file.json", "from_stdin.json", "no_huge_pages.json"):
            with open(name) as f:
                r = json.load(f)
            models.append((r["model"]["A"], r["model"]["B"], r["model"]["C"], r["model"]["K"],
                           r["validation"]["fit_percent"]))
        # Bit-identical: the same bytes parsed by the same code.
        check(models[0] == models[1], "stdin gave a different model")
        check(models[0] == models[2], "LOOPID_HUGE_PAGES=0 gave a different model")
        with open("empty.csv", "w") as f:
            pass
        expect(loopid, 2, "identify", "empty.csv", stderr_has=("empty.csv:1: empty file: no header row",))
    elif case == "quiet_stdout_json":
        out, err = expect(loopid, 0, "identify", "good.csv", "--quiet", "--out", "-")
        r = json.loads(out)
        check("model" in r, "--out - did not print the result JSON")
    elif case == "diagnose":
        # No prior: the identified model is the baseline; the findings table is printed.
        expect(loopid, 0, "diagnose", "good.csv", "--out", "d.json", stdout_has=("diagnosis   baseline identified",))
        with open("d.json") as f:
            d = json.load(f)["diagnosis"]
        check(isinstance(d, dict) and d["baseline"] == "identified", "diagnosis object")
        causes = {"none", "missing_mode", "input_delay", "output_offset", "input_offset", "gain_error",
                  "input_saturation", "friction", "time_variation", "periodic_disturbance"}
        check(len(d["findings"]) >= 1 and all(f["cause"] in causes for f in d["findings"]), "findings %r" % d["findings"])
    elif case == "diagnose_offset":
        # A sensor bias of 0.5 hidden in the data; the prior is the plant without it.
        out, _ = expect(loopid, 0, "diagnose", "offset.csv", "--prior", "plant.json", "--out", "o.json",
                        stdout_has=("output_offset",))
        with open("o.json") as f:
            d = json.load(f)["diagnosis"]
        top = d["findings"][0]
        check(top["cause"] == "output_offset", "top finding %r" % top)
        # Offset within 20 % (the diagnosis issue's tolerance).
        check(abs(top["parameters"]["offset"][0] - 0.5) <= 0.1, "offset %r" % top["parameters"])
        check(top["gain_percent"][0] >= 1.0 and d["fit_percent_after"][0] > d["fit_percent_before"][0],
              "gain %r" % top)
        check(d["extended_model"]["output_offset"][0] == top["parameters"]["offset"][0], "extended model")
    elif case == "ragged":
        expect(loopid, 2, "identify", "ragged.csv", stderr_has=("ragged.csv:18:4: ragged row",))
    elif case == "nonnumeric":
        expect(loopid, 2, "identify", "nonnumeric.csv",
               stderr_has=("nonnumeric.csv:6:4: non-numeric cell 'abc' in column y1",))
    elif case == "constant_input":
        expect(loopid, 2, "identify", "constant.csv", stderr_has=("input u1 is constant: no excitation",))
    elif case == "missing_file":
        expect(loopid, 2, "identify", "does_not_exist.csv", stderr_has=("does_not_exist.csv",))
    elif case == "missing_validation_file":
        expect(loopid, 2, "identify", "good.csv", "--validate", "nope.csv", stderr_has=("nope.csv",))
    elif case == "unknown_flag":
        expect(loopid, 2, "identify", "good.csv", "--colour", "red", stderr_has=("unknown option '--colour'", "usage"))
    elif case == "unknown_command":
        expect(loopid, 2, "identfy", "good.csv", stderr_has=("unknown command", "usage"))
    elif case == "no_arguments":
        expect(loopid, 2, stderr_has=("usage",))
    elif case == "bad_flag_value":
        expect(loopid, 2, "identify", "good.csv", "--order", "four", stderr_has=("--order",))
        expect(loopid, 2, "identify", "good.csv", "--method", "spectral", stderr_has=("unknown method",))
        expect(loopid, 2, "identify", "good.csv", "--holdout", "1.5", stderr_has=("--holdout",))
        expect(loopid, 2, "identify", "good.csv", "--dt", "0.02", stderr_has=("good.csv", "disagrees"))
    elif case == "help_version":
        expect(loopid, 0, "--help", stdout_has=("loopid identify", "exit codes"))
        expect(loopid, 0, "identify", "--help", stdout_has=("--markov-order",))
        out, _ = expect(loopid, 0, "--version")
        check(out.startswith("loopid "), "version output %r" % out)
    elif case == "bad_prior":
        with open("prior.json", "w") as f:
            f.write('{"model": {"dt": 0.01, "A": [[0.9, 0], [0, 0.5]], "B": [[1], [0], [0]], "C": [[1, 1]]}}\n')
        expect(loopid, 2, "identify", "good.csv", "--prior", "prior.json",
               stderr_has=("prior.json: model.B: 3 rows, expected 2",))
        with open("syntax.json", "w") as f:
            f.write('{\n  "dt": 0.01,\n  "A": [[0.9]],,\n}\n')
        expect(loopid, 2, "identify", "good.csv", "--prior", "syntax.json", stderr_has=("syntax.json:3:",))
    elif case == "good_prior":
        with open("prior.json", "w") as f:
            f.write('{"model": {"dt": 0.01, "A": [[0.95, 0.2], [-0.2, 0.95]], "B": [[0], [0.1]], "C": [[1, 0]]},'
                    ' "controller": {"type": "state_space", "dt": 0.01, "D": [[1, -0.3]], "inputs": ["r1", "y1"]}}\n')
        expect(loopid, 0, "identify", "good.csv", "--prior", "prior.json", "--order", "2", "--out", "p.json",
               stdout_has=("prior fit",))
        r = check_result("p.json")
        prior_fit = r["validation"]["prior"]["fit_percent"][0]
        check(prior_fit > 95, "the true plant as prior should fit > 95 %%, got %r" % prior_fit)
        check(r["validation"]["step_response"]["prior"] is not None, "step_response.prior missing")
    elif case == "identification_failed":
        expect(loopid, 3, "identify", "good.csv", "--markov-order", "1500", stderr_has=("identification failed",))
    elif case == "simulate":
        expect(loopid, 0, "simulate", "plant.json", "input.csv", "--out", "sim.csv")
        with open("sim.csv") as f:
            lines = f.read().splitlines()
        check(lines[0] == "t,u1,y1", "header %r" % lines[0])
        check(len(lines) == 51, "expected 50 rows, got %d" % (len(lines) - 1))
        # Independent simulation of x+ = A x + B u, y = C x from x0 = 0.
        x1 = x2 = 0.0
        for k, line in enumerate(lines[1:]):
            t, u, y = (float(v) for v in line.split(","))
            check(abs(t - 0.01 * k) < 1e-12, "t at row %d: %r" % (k, t))
            check(abs(y - x1) < 1e-12, "y at row %d: %r, expected %r" % (k, y, x1))
            x1, x2 = 0.95 * x1 + 0.2 * x2, -0.2 * x1 + 0.95 * x2 + 0.1 * u
        expect(loopid, 2, "simulate", "plant.json", "ragged.csv", stderr_has=("ragged.csv:18:4",))
        expect(loopid, 2, "simulate", "plant.json", stderr_has=("usage",))
    elif case == "unwritable_output":
        expect(loopid, 2, "identify", "good.csv", "--quiet", "--out", os.path.join("no_such_dir", "r.json"),
               stderr_has=("no_such_dir",))
    else:
        raise Failure("unknown case %s" % case)


if __name__ == "__main__":
    try:
        main()
    except Failure as e:
        print("FAIL: %s" % e)
        sys.exit(1)
    print("ok")
