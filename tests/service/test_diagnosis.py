"""The diagnosis over HTTP against a real loopid-server: a closed-loop run with
an input delay the prior lacks (JSON spec with the prior model), and the spec's
`diagnose` switch. The accuracy over many random plants and causes belongs to
the core tests (tests/test_core_diagnose.cpp); this checks the service carries
the diagnosis end to end."""

import random

from service_common import ServiceTest, main

DT = 0.01
DELAY = 3


def delayed_csv(samples=3000, seed=7, noise=0.01, delay=DELAY):
    """y(k) = 1.5 y(k-1) - 0.7 y(k-2) + u(k-1-d) + 0.5 u(k-2-d) + e(k), under
    u(k) = r(k) - 0.05 y(k) with a random binary r held 5 samples; the rig starts at rest."""
    rng = random.Random(seed)
    ys = [0.0, 0.0]
    us = [0.0] * (delay + 2)
    lines = ["t,r1,u1,y1"]
    r = 0.0
    for k in range(samples):
        if k % 5 == 0:
            r = rng.choice((-1.0, 1.0))
        y = 1.5 * ys[-1] - 0.7 * ys[-2] + us[-1 - delay] + 0.5 * us[-2 - delay] + rng.gauss(0.0, noise)
        u = r - 0.05 * y
        lines.append("%.6f,%.10g,%.10g,%.10g" % (k * DT, r, u, y))
        ys.append(y)
        us.append(u)
    return "\n".join(lines) + "\n"


# The same plant without the delay, in observer-canonical form.
PRIOR = {"model": {"dt": DT, "A": [[1.5, 1.0], [-0.7, 0.0]], "B": [[1.0], [0.5]], "C": [[1.0, 0.0]], "D": [[0.0]]}}


class Diagnosis(ServiceTest):
    def test_hidden_delay_is_found(self):
        spec = {"dataset": {"csv": delayed_csv()}, "prior_model": PRIOR}
        r = self.succeeded(self.server.submit_spec(spec), timeout=120)["result"]
        d = r["diagnosis"]
        self.assertIsInstance(d, dict, r.get("diagnosis_requested"))
        self.assertEqual(d["baseline"], "prior")
        self.assertEqual(d["simulation"], "open_loop")  # the prior is stable
        top = d["findings"][0]
        self.assertEqual(top["cause"], "input_delay", d["findings"])
        # Delay within one sample (the diagnosis issue's tolerance), seconds = samples * dt.
        self.assertLessEqual(abs(top["parameters"]["samples"] - DELAY), 1, top)
        self.assertAlmostEqual(top["parameters"]["seconds"], top["parameters"]["samples"] * DT, places=12)
        self.assertGreaterEqual(top["gain_percent"][0], 1.0, top)
        self.assertGreater(d["fit_percent_after"][0], d["fit_percent_before"][0])
        self.assertIn("cross-correlated", top["evidence"])
        # Accepted by statistics: significant on the identification data and
        # confirmed on the held-out data (levels 1e-3 both, docs/diagnosis.md).
        self.assertEqual(top["status"], "confirmed", top)
        self.assertNotIn("status_reason", top)
        self.assertLessEqual(top["p_value"], 1e-3, top)
        self.assertLessEqual(top["held_out_p_value"], 1e-3, top)
        # The delay's 95 % set contains the estimate; seconds as an interval around it.
        self.assertIn(top["parameters"]["samples"], top["parameter_intervals"]["samples"], top)
        lo, hi = top["parameter_intervals"]["seconds"]
        self.assertLessEqual(lo, top["parameters"]["seconds"] + 1e-12)
        self.assertGreaterEqual(hi, top["parameters"]["seconds"] - 1e-12)
        ext = d["extended_model"]
        self.assertEqual(ext["input_delay_samples"], top["parameters"]["samples"])
        # The delay is realised as shift-register states: order 2 + delay.
        self.assertEqual(ext["order"], 2 + top["parameters"]["samples"])
        self.assertEqual(len(ext["A"]), ext["order"])

    def test_diagnose_switch(self):
        spec = {"dataset": {"csv": delayed_csv(1500)}, "prior_model": PRIOR, "diagnose": False}
        r = self.succeeded(self.server.submit_spec(spec), timeout=120)["result"]
        self.assertIsNone(r["diagnosis"])
        self.assertFalse(r["diagnosis_requested"])


if __name__ == "__main__":
    main()
