"""`method: recursive` and `method: frequency` over HTTP against a real
loopid-server: raw CSV and JSON-spec submissions, FRF CSV bodies, and the
problem documents of bad FRF input. The numbers belong to the core tests;
these check that the service carries the methods end to end."""

import cmath
import json

from service_common import ServiceTest, main, small_csv

DT = 0.01


def frf_csv(count=150):
    """Exact FRF of x+ = A x + B u, y = C x with A = [[0.95, 0.2], [-0.2, 0.95]],
    B = [0, 0.1]^T, C = [1, 0] (poles 0.95 +- 0.2i) at dt = 0.01 s."""
    lines = ["f,G11_re,G11_im"]
    for k in range(count):
        f = 0.1 + 44.9 * k / (count - 1)
        z = cmath.exp(2j * cmath.pi * f * DT)
        g = 0.2 * 0.1 / ((z - 0.95) ** 2 + 0.04)
        lines.append("%.15g,%.15g,%.15g" % (f, g.real, g.imag))
    return "\n".join(lines) + "\n"


class Methods(ServiceTest):
    def test_recursive_csv(self):
        r = self.succeeded(self.server.submit_csv(small_csv(2000), "method=recursive"))["result"]
        self.assertEqual(r["method"], "recursive")
        x = r["recursive"]
        for key in ("t", "theta", "innovation_variance", "observability_indices", "alpha"):
            self.assertIn(key, x)
        self.assertLessEqual(len(x["t"]), 2000)
        self.assertEqual(len(x["theta"]), len(x["parameter_names"]))
        self.assertEqual(sum(x["observability_indices"]), r["model"]["order"])
        self.assertIsNone(r["arx"])
        self.assertIsNone(r["markov_order"])
        for key in ("solver", "regressors", "rows", "batch_rank", "offset", "batch_residual_variance"):
            self.assertIn(key, x)

    def test_recursive_spec_options(self):
        spec = {"dataset": {"csv": small_csv(2000)}, "method": "recursive", "order": 2,
                "recursive": {"alpha_poles": [0.6, 0.6], "memory": "inf"}}
        r = self.succeeded(self.server.submit_spec(spec))["result"]
        self.assertEqual(r["recursive"]["alpha_poles"], [0.6, 0.6])
        self.assertEqual(r["recursive"]["memory_samples"], "inf")
        self.assertEqual(r["spec"]["recursive"]["memory"], "inf")

    def test_frequency_frf_body(self):
        r = self.succeeded(self.server.submit_csv(frf_csv(), "method=frequency&dt=0.01&order=2"))["result"]
        self.assertEqual(r["method"], "frequency")
        x = r["frequency"]
        self.assertEqual(len(x["f"]), 150)
        self.assertIsNone(x["welch"])
        self.assertGreater(x["fit_percent"][0], 99.999)
        poles = sorted(complex(*m["eigenvalue"]).imag for m in r["modes"])
        self.assertAlmostEqual(poles[1], 0.2, places=6)
        self.assertIsNone(r["arx"])
        self.assertIsNone(r["markov_order"])
        for key in ("degree", "degree_rule", "degree_candidates", "solver", "rank", "unknowns", "rows"):
            self.assertIn(key, x)

    def test_frequency_degree(self):
        r = self.succeeded(self.server.submit_csv(frf_csv(), "method=frequency&dt=0.01&degree=2"))["result"]
        self.assertEqual(r["frequency"]["degree"], 2)
        self.assertEqual(r["spec"]["frequency"]["degree"], 2)
        r = self.succeeded(self.server.submit_spec({"dataset": {"csv": frf_csv()}, "method": "frequency", "dt": 0.01,
                                                   "markov_order": 2}))["result"]
        self.assertEqual(r["frequency"]["degree"], 2)
        doc = self.assertProblem(self.server.submit_spec({"dataset": {"csv": frf_csv()}, "method": "frequency",
                                                          "dt": 0.01, "markov_order": 3, "frequency": {"degree": 2}}),
                                 400, "markov_order")
        self.assertEqual(doc["errors"][0]["field"], "frequency.degree")

    def test_frequency_time_data(self):
        r = self.succeeded(self.server.submit_csv(small_csv(4000), "method=frequency&order=2"))["result"]
        self.assertIsInstance(r["frequency"]["welch"], dict)
        self.assertIn("segment_length", r["frequency"]["welch"])
        self.assertIsNotNone(r["validation"]["fit_percent"])

    def test_frf_problems(self):
        doc = self.assertProblem(self.server.submit_csv(frf_csv(), "method=frequency"), 400, "dt")
        self.assertEqual(doc["errors"][0]["field"], "dt")
        # dt = 0.02: Nyquist 25 Hz; the first row above it is located.
        doc = self.assertProblem(self.server.submit_csv(frf_csv(), "method=frequency&dt=0.02"), 400, "nyquist")
        self.assertGreater(doc["errors"][0]["line"], 1)
        self.assertProblem(self.server.submit_spec({"dataset": {"csv": frf_csv()}, "method": "frequency", "dt": 0.01,
                                                    "diagnose": True}), 422, "diagnosis")
        self.assertProblem(self.server.submit_spec({"dataset": {"csv": small_csv()}, "method": "recursive",
                                                    "recursive": {"colour": "red"}}), 400, "recursive.colour")
        # The dataset store takes time-domain data only (README): an FRF is sent inline.
        self.assertProblem(self.server.json("POST", "/v1/datasets", frf_csv(), {"Content-Type": "text/csv"}), 400)


if __name__ == "__main__":
    main()
