"""The report page in a real browser: a real loopid-server runs a SISO job
with a prior (and its diagnosis), a 2x2, an open-loop-unstable closed-loop,
a frequency and a recursive job, and one whose output column is named
<script>alert(1)</script>; headless Chromium (tests/browser/check_report.js,
puppeteer-core) loads each report and checks: no console error, no network
request, no script run; every chart holds data; every number printed from
the result equals the result JSON's at the printed precision; the sections
are there. Screenshots go to report-screenshots/ in the test's working
directory (the build folder's tests/service)."""

import json
import os
import shutil
import subprocess
import urllib.parse

from service_common import ROOT, ServiceTest, main
from test_diagnosis import PRIOR, delayed_csv

EXAMPLES = os.path.join(ROOT, "examples")
NODE_TOOL = os.path.join(ROOT, "tests", ".node", "node_modules", "puppeteer-core")
SECTIONS = ["compare", "diagnosis", "order", "residuals", "poles", "frequency", "model"]
EVIL = "<script>alert(1)</script>"


def example(name):
    with open(os.path.join(EXAMPLES, name), encoding="utf-8") as f:
        return f.read()


class ReportInBrowser(ServiceTest):
    def test_reports_in_chromium(self):
        self.assertTrue(os.path.isdir(NODE_TOOL), "puppeteer-core missing: run scripts/install-test-deps.sh")
        chromium = os.environ.get("LOOPID_CHROMIUM", "/usr/bin/chromium")
        self.assertTrue(shutil.which(chromium) or os.path.exists(chromium), "chromium missing")
        siso = example("closed_loop_siso.csv")
        evil = siso.replace("t,r1,u1,y1", "t,r1,u1," + EVIL, 1)
        jobs = [
            ("siso_prior", self.server.submit_spec({"dataset": {"csv": delayed_csv()}, "prior_model": PRIOR}), 20, []),
            ("mimo_2x2", self.server.submit_csv(example("closed_loop_mimo.csv"), "method=ocid"), 20, []),
            ("unstable", self.server.submit_csv(example("closed_loop_unstable.csv"), "method=ocid"), 8, []),
            ("frequency", self.server.submit_csv(example("closed_loop_mimo.csv"), "method=frequency"), 12, []),
            ("recursive", self.server.submit_csv(siso, "method=recursive"), 6, []),
            ("column_named_script",
             self.server.submit_csv(evil, "inputs=u1&references=r1&outputs=" + urllib.parse.quote(EVIL)), 6, [EVIL]),
        ]
        out = os.path.abspath("report-screenshots")
        os.makedirs(out, exist_ok=True)
        cases = []
        for name, response, min_charts, text in jobs:
            done = self.succeeded(response, timeout=180)
            result_file = os.path.join(out, name + ".json")
            with open(result_file, "w", encoding="utf-8") as f:
                json.dump(done["result"], f)
            cases.append({"name": name, "url": self.server.url + "/v1/jobs/%s/report" % done["id"],
                          "result": result_file, "min_charts": min_charts, "sections": SECTIONS, "text": text})
        # The diagnosis of the SISO job drew its evidence.
        self.assertEqual(json.load(open(cases[0]["result"]))["diagnosis"]["findings"][0]["cause"], "input_delay")
        cases_file = os.path.join(out, "cases.json")
        with open(cases_file, "w", encoding="utf-8") as f:
            json.dump(cases, f)
        run = subprocess.run(["node", os.path.join(ROOT, "tests", "browser", "check_report.js"), cases_file, out],
                             capture_output=True, text=True, timeout=300)
        print(run.stdout + run.stderr)
        self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        self.assertEqual(run.stdout.count("\nok   ") + run.stdout.startswith("ok   "), len(cases), run.stdout)
        for name, *_ in jobs:
            self.assertGreater(os.path.getsize(os.path.join(out, name + ".png")), 10000)


if __name__ == "__main__":
    main()
