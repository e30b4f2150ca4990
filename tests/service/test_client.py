"""The Python client (module and CLI) end to end against a real server."""

import json
import os
import pty
import select
import subprocess
import tempfile

from service_common import ROOT, ServiceTest, gen_data, main, run_script, small_csv
import loopid_client

CLIENT = os.path.join(ROOT, "clients", "python", "loopid_client.py")


class ClientEndToEnd(ServiceTest):
    def client(self):
        return loopid_client.Client(self.server.url)

    def test_module(self):
        c = self.client()
        self.assertTrue(c.ready())
        job = c.submit_csv(small_csv(500, seed=41), method="ocid", order="auto")
        self.assertIn(job["status"], ("queued", "running", "succeeded"))
        seen = []
        done = c.wait(job["id"], timeout=60, on_progress=seen.append)
        self.assertEqual(done["status"], "succeeded", done)
        self.assertTrue(seen)
        result = c.result(job["id"])
        self.assertEqual(result["model"], done["result"]["model"])
        self.assertIn("<html", c.report(job["id"]))
        self.assertIn(job["id"], [j["id"] for j in c.iter_jobs(page_size=1)])
        text = loopid_client.summary(done)
        self.assertIn("order:", text)
        self.assertIn("Hankel singular values", text)
        # A complex pair is one mode in the summary and in the report; the
        # JSON keeps one entry per eigenvalue.
        modes = done["result"]["modes"]
        distinct = sum(1 for m in modes if m["eigenvalue"][1] >= 0)
        self.assertEqual(text.count("\nmode: "), min(distinct, 8), text)
        modes_table = c.report(job["id"]).split('<table class="modes">')[1].split("</table>")[0]
        self.assertEqual(modes_table.count("<tr><td>"), distinct, modes_table)

        spec_job = c.submit({"dataset": gen_data.closed_loop_signals(400, seed=42), "method": "okid"},
                            idempotency_key="client-key-1")
        again = c.submit({"dataset": gen_data.closed_loop_signals(400, seed=42), "method": "okid"},
                         idempotency_key="client-key-1")
        self.assertEqual(spec_job["id"], again["id"])
        self.assertEqual(c.wait(spec_job["id"], 60)["status"], "succeeded")

        mp = c.submit_multipart(small_csv(500, seed=43), spec={"order": 2}, validation=small_csv(200, seed=44),
                                method="ocid")
        self.assertEqual(c.wait(mp["id"], 60)["result"]["model"]["order"], 2)

        ds = c.upload_dataset(small_csv(300, seed=45))
        self.assertEqual(c.dataset(ds["id"])["sha256"], ds["sha256"])
        self.assertIn("loopid_jobs", c.metrics())

        with self.assertRaises(loopid_client.LoopidError) as ctx:
            c.submit_csv("t,u1,y1\n0,1\n", method="ocid")
        self.assertEqual(ctx.exception.status, 400)
        self.assertTrue(ctx.exception.problem)
        with self.assertRaises(loopid_client.LoopidError) as ctx:
            c.status("job_00000000000000000000000000000000")
        self.assertEqual(ctx.exception.status, 404)

    def test_summary_of_a_diagnosed_job(self):
        # The prior's fit, each finding (cause, status, gain, parameters) and the report's URL.
        job = {"id": "job_x", "status": "succeeded", "attempt": 1,
               "result": {"method": "ocid", "model": {"order": 2}, "hankel_singular_values": [1.0, 0.5],
                          "validation": {"fit_percent": [90.0], "simulation": "open_loop",
                                         "prior": {"fit_percent": [61.25], "simulation": "open_loop"}},
                          "diagnosis": {"baseline": "prior", "fit_percent_before": [61.25],
                                        "findings": [{"cause": "input_delay", "status": "confirmed",
                                                      "gain_percent": [28.5], "parameters": {"samples": 3}}]}}}
        text = loopid_client.summary(job, report_url="http://h/v1/jobs/job_x/report")
        self.assertIn("prior fit [%]: 61.25 (open_loop simulation)", text)
        self.assertIn("diagnosis (baseline prior, fit before 61.25 %):", text)
        self.assertRegex(text, r"input_delay +confirmed +gain 28.50 points +samples=3")
        self.assertIn("report: http://h/v1/jobs/job_x/report", text)

    def test_summary_modes(self):
        # Pairs (in either order), a real mode, a lone complex eigenvalue whose
        # conjugate is not listed, and an entry with null numbers.
        modes = [{"eigenvalue": [0.9, -0.2], "frequency_hz": 3.0, "damping_ratio": 0.1, "stable": True},
                 {"eigenvalue": [0.5, 0.0], "frequency_hz": 0.0, "damping_ratio": 1.0, "stable": True},
                 {"eigenvalue": [0.9, 0.2], "frequency_hz": 3.0, "damping_ratio": 0.1, "stable": True},
                 {"eigenvalue": [0.1, 0.7], "frequency_hz": 20.0, "damping_ratio": 0.05, "stable": True},
                 {"eigenvalue": [0.1, -0.7], "frequency_hz": 20.0, "damping_ratio": 0.05, "stable": True},
                 {"eigenvalue": [1.1, 0.3], "frequency_hz": 5.0, "damping_ratio": -0.02, "stable": False},
                 {"eigenvalue": [None, None], "frequency_hz": None, "damping_ratio": None, "stable": True}]
        got = loopid_client.summary_modes(modes)
        self.assertEqual([(m["eigenvalue"], m["pair"]) for m in got],
                         [([0.5, 0.0], False), ([0.9, 0.2], True), ([0.1, 0.7], True), ([1.1, 0.3], False),
                          ([None, None], False)])
        self.assertEqual(loopid_client.summary_modes(None), [])

    def cli(self, *args):
        env = dict(os.environ, LOOPID_URL=self.server.url)
        return run_script(CLIENT, args, capture_output=True, text=True, timeout=120, env=env)

    def test_cli(self):
        d = tempfile.mkdtemp(prefix="loopid-cli-")
        try:
            data = os.path.join(d, "run.csv")
            with open(data, "w") as f:
                f.write(small_csv(500, seed=51))
            p = self.cli("submit", data, "--method", "ocid", "--wait")
            self.assertEqual(p.returncode, 0, p.stderr)
            self.assertIn("succeeded", p.stdout)
            self.assertIn("order:", p.stdout)
            job_id = p.stdout.split()[1]
            self.assertIn("url %s/v1/jobs/%s" % (self.server.url, job_id), p.stdout)
            self.assertIn("report: %s/v1/jobs/%s/report" % (self.server.url, job_id), p.stdout)
            self.assertNotIn("\r[", p.stderr)  # no progress bar when standard error is not a terminal

            p = self.cli("wait", job_id)
            self.assertEqual(p.returncode, 0, p.stderr)
            # On a terminal, `wait` draws the progress bar with the stage on standard error.
            master, slave = pty.openpty()
            try:
                q = run_script(CLIENT, ["submit", data, "--method", "ocid", "--wait"], stdout=subprocess.PIPE,
                               stderr=slave, text=True, timeout=120, env=dict(os.environ, LOOPID_URL=self.server.url))
                os.close(slave)
                slave = None
                drawn = b""
                while select.select([master], [], [], 0.5)[0]:
                    try:
                        chunk = os.read(master, 65536)
                    except OSError:
                        break
                    if not chunk:
                        break
                    drawn += chunk
            finally:
                if slave is not None:
                    os.close(slave)
                os.close(master)
            self.assertEqual(q.returncode, 0, q.stdout)
            self.assertIn(b"\r[", drawn)
            self.assertRegex(drawn.decode(errors="replace"), r"\] +(\d+) % (queued|parse|arx|markov|era|refinement|"
                                                             r"validation|diagnosis|report|done|succeeded)")
            out = os.path.join(d, "result.json")
            p = self.cli("result", job_id, "--out", out)
            self.assertEqual(p.returncode, 0, p.stderr)
            with open(out) as f:
                self.assertIn("model", json.load(f))
            html = os.path.join(d, "report.html")
            p = self.cli("report", job_id, "--out", html)
            self.assertEqual(p.returncode, 0, p.stderr)
            with open(html) as f:
                self.assertIn(job_id, f.read())
            p = self.cli("list")
            self.assertIn(job_id, p.stdout)

            # Multipart from the CLI: a validation run and spec fields from a file.
            val = os.path.join(d, "step.csv")
            with open(val, "w") as f:
                f.write(small_csv(300, seed=52))
            spec = os.path.join(d, "spec.json")
            with open(spec, "w") as f:
                json.dump({"order": 2}, f)
            p = self.cli("submit", data, "--validation", val, "--spec", spec, "--method", "ocid", "--wait",
                         "--idempotency-key", "cli-mp-1")
            self.assertEqual(p.returncode, 0, p.stderr)
            self.assertIn("order: 2", p.stdout)
            again = self.cli("submit", data, "--validation", val, "--spec", spec, "--method", "ocid",
                             "--idempotency-key", "cli-mp-1")
            self.assertEqual(again.stdout.split()[1], p.stdout.split()[1])

            p = self.cli("dataset", data)
            self.assertEqual(p.returncode, 0, p.stderr)
            self.assertIn('"sha256"', p.stdout)
            p = self.cli("cancel", job_id)
            self.assertEqual(p.returncode, 2)  # already finished: 409
            self.assertIn("409", p.stderr)

            bad = os.path.join(d, "bad.csv")
            with open(bad, "w") as f:
                f.write("t,u1,y1\n0,1,2\n1,x,3\n")
            p = self.cli("submit", bad)
            self.assertEqual(p.returncode, 2)
            self.assertIn("error:", p.stderr)

            p = run_script(CLIENT, ["--url", "http://127.0.0.1:9", "list"], capture_output=True, text=True, timeout=60)
            self.assertEqual(p.returncode, 3)
            self.assertIn("cannot reach", p.stderr)
        finally:
            import shutil
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
