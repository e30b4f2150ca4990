#!/usr/bin/env python3
"""api/openapi.yaml lints clean: no error and no warning of Redocly CLI's
built-in `recommended` rules, with the version scripts/install-test-deps.sh
pins, installed in tests/.node/.

    python3 tests/repo/check_openapi_lint.py

The linter runs in an empty temporary folder, so no redocly.yaml or ignore
file can change the rules. Every problem is printed (severity, rule, line,
message); any problem fails the check (exit 1), and so does a missing or
different linter.
"""
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = os.path.join(ROOT, "api", "openapi.yaml")
INSTALL = os.path.join(ROOT, "scripts", "install-test-deps.sh")
NODE_DIR = os.path.join(ROOT, "tests", ".node")
CLI = os.path.join(NODE_DIR, "node_modules", ".bin", "redocly")
PACKAGE = os.path.join(NODE_DIR, "node_modules", "@redocly", "cli", "package.json")


def fail(message):
    print("check_openapi_lint: " + message, file=sys.stderr)
    sys.exit(1)


def pinned_version():
    with open(INSTALL, encoding="utf-8") as f:
        m = re.search(r"^redocly_version=(\S+)$", f.read(), re.M)
    if not m:
        fail("no redocly_version= line in %s" % INSTALL)
    return m.group(1)


def check_installed():
    want = pinned_version()
    if not os.path.exists(CLI) or not os.path.exists(PACKAGE):
        fail("Redocly CLI is not installed in tests/.node: run scripts/install-test-deps.sh")
    with open(PACKAGE, encoding="utf-8") as f:
        have = json.load(f).get("version")
    if have != want:
        fail("tests/.node has Redocly CLI %s, the pinned version is %s: run scripts/install-test-deps.sh"
             % (have, want))
    if shutil.which("node") is None:
        fail("node is not on PATH (Redocly CLI needs Node 20 or later)")
    return want


def lint():
    env = dict(os.environ, REDOCLY_TELEMETRY="off", REDOCLY_SUPPRESS_UPDATE_NOTICE="true", NO_COLOR="1")
    with tempfile.TemporaryDirectory(prefix="loopid-lint-") as cwd:
        p = subprocess.run([CLI, "lint", "--format=json", "--max-problems=1000", SPEC], cwd=cwd, env=env,
                           capture_output=True, text=True, timeout=60)
    try:
        return json.loads(p.stdout)
    except ValueError:
        fail("redocly lint (exit %d) printed no JSON report:\n%s\n%s" % (p.returncode, p.stdout, p.stderr))


def main():
    version = check_installed()
    report = lint()
    problems = report.get("problems", [])
    for problem in problems:
        where = problem.get("location") or [{}]
        line = where[0].get("start", {}).get("line", "?")
        print("api/openapi.yaml:%s: %s %s: %s (%s)" % (line, problem.get("severity"), problem.get("ruleId"),
                                                     problem.get("message"), where[0].get("pointer", "")))
    totals = report.get("totals", {})
    print("redocly %s lint api/openapi.yaml: %s errors, %s warnings" % (version, totals.get("errors"),
                                                                      totals.get("warnings")))
    if problems or totals.get("errors") or totals.get("warnings"):
        sys.exit(1)


if __name__ == "__main__":
    main()
