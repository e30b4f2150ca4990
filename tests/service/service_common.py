"""Helpers for the service tests: start a real loopid-server process on a
free loopback port with a temporary SQLite store, and talk HTTP to it with
the standard library only.

Every response a service test receives is checked against api/openapi.yaml
(openapi_check.py): urllib requests (these helpers, the project's Python
client, and through `run_script` its CLI) by the handler installed below;
http.client exchanges and raw sockets through `check_response` and
`check_raw`. Only raw requests that do not parse as HTTP go unchecked: they
name no operation of the spec."""

import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest
import urllib.error
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "clients", "python"))
sys.path.insert(0, HERE)

import gen_data  # noqa: E402
import openapi_check  # noqa: E402
from openapi_check import check as check_response, check_raw, run_script  # noqa: E402,F401

openapi_check.install()

# Waits and deadlines are multiplied by LOOPID_TEST_SLOWDOWN (default 1):
# under ThreadSanitizer the server runs 10-20x slower (scripts/sanitize.sh
# sets 20), and a test must then fail on what the server did, not on how
# long it took. Bounds that are themselves the subject of a test (a hang
# bound, --header-timeout) are not scaled.
SLOWDOWN = max(1.0, float(os.environ.get("LOOPID_TEST_SLOWDOWN", "1") or "1"))


def scaled(seconds):
    """`seconds` times LOOPID_TEST_SLOWDOWN."""
    return seconds * SLOWDOWN


# The store under test: SQLite (default) or, with LOOPID_TEST_STORE=postgresql,
# the throwaway PostgreSQL cluster the ctest fixture `pg.start` started
# (its URL in $LOOPID_TEST_PG_DIR/url, or LOOPID_TEST_PG_URL). Each SQLite
# path a test names becomes its own database there, so tests that restart a
# server on the same store still share it.
STORE = os.environ.get("LOOPID_TEST_STORE", "sqlite")
_pg_databases = set()


def pg_base_url():
    url = os.environ.get("LOOPID_TEST_PG_URL")
    if not url:
        with open(os.path.join(os.environ["LOOPID_TEST_PG_DIR"], "url"), encoding="utf-8") as f:
            url = f.read().strip()
    return url


def pg_url_for(db_path):
    """A fresh PostgreSQL database for the SQLite path `db_path` (created
    on first use), as a URL."""
    import hashlib
    base = pg_base_url()
    name = "t_%d_%s" % (os.getpid(), hashlib.sha1(os.path.abspath(db_path).encode()).hexdigest()[:12])
    if name not in _pg_databases:
        subprocess.run(["psql", "-q", "-v", "ON_ERROR_STOP=1", base, "-c", "CREATE DATABASE %s" % name],
                       check=True, capture_output=True)
        _pg_databases.add(name)
    return base.rsplit("/", 1)[0] + "/" + name


def store_url(db_path):
    """The --store URL of the store under test for the SQLite path `db_path`."""
    return pg_url_for(db_path) if STORE == "postgresql" else "sqlite:" + db_path


def sqlite_only(reason):
    """Skips a test of the SQLite file itself when the suite runs on PostgreSQL."""
    return unittest.skipIf(STORE == "postgresql", "SQLite store only: " + reason)


def server_binary():
    path = os.environ.get("LOOPID_SERVER")
    if path:
        return path
    for candidate in ("build", "build-srv"):
        p = os.path.join(ROOT, candidate, "loopid-server")
        if os.path.exists(p):
            return p
    raise RuntimeError("set LOOPID_SERVER to the loopid-server binary")


class Server:
    """A loopid-server child process. `start()` waits for its
    'listening on http://HOST:PORT' line."""

    def __init__(self, workdir=None, db=None, args=(), env=None, store=None):
        self.store = store  # a --store URL instead of the store under test
        self.own_dir = workdir is None
        self.workdir = workdir or tempfile.mkdtemp(prefix="loopid-svc-")
        self.db = db or os.path.join(self.workdir, "store", "loopid.db")
        self.args = list(args)
        self.env = dict(os.environ)
        for k in list(self.env):
            if k.startswith("LOOPID_") and k != "LOOPID_SERVER":
                del self.env[k]
        self.env.update(env or {})
        self.proc = None
        self.url = None
        self.port = None
        self.log_path = None
        self.log_index = 0

    def start(self, timeout=15):
        self.log_index += 1
        self.log_path = os.path.join(self.workdir, "server-%d.log" % self.log_index)
        self.log_file = open(self.log_path, "wb")
        cmd = [server_binary(), "--listen", "127.0.0.1:0", "--store", self.store or store_url(self.db)] + self.args
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self.log_file, env=self.env, cwd=self.workdir)
        deadline = time.time() + scaled(timeout)
        line = b""
        while time.time() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.2)
            if ready:
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    break
                line += chunk
                if b"\n" in line:
                    break
            if self.proc.poll() is not None:
                break
        text = line.decode(errors="replace").strip()
        if not text.startswith("listening on http://"):
            self.proc.kill()
            self.proc.wait()
            raise RuntimeError("server did not start: %r; log:\n%s" % (text, self.log()))
        self.url = text[len("listening on "):]
        self.port = int(self.url.rsplit(":", 1)[1])
        return self

    def log(self):
        try:
            with open(self.log_path, "rb") as f:
                return f.read().decode(errors="replace")
        except OSError:
            return ""

    def log_lines(self):
        out = []
        for line in self.log().splitlines():
            line = line.strip()
            if line:
                out.append(json.loads(line))
        return out

    def stop(self, sig=signal.SIGTERM, timeout=60):
        """Signals the server and waits; returns its exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout=scaled(timeout))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
            raise AssertionError("server did not exit within %s s after signal %s" % (timeout, sig))
        finally:
            self.proc.stdout.close()
            self.log_file.close()
        self.proc = None
        return code

    def kill9(self):
        return self.stop(signal.SIGKILL)

    def cleanup(self):
        if self.proc is not None:
            try:
                self.stop(signal.SIGKILL, timeout=10)
            except Exception:
                pass
        if self.own_dir and not os.environ.get("LOOPID_KEEP_TEST_DIRS"):
            shutil.rmtree(self.workdir, ignore_errors=True)

    # ---- HTTP --------------------------------------------------------------

    def request(self, method, path, body=None, headers=None, timeout=90):
        """Returns (status, headers dict with lower-case names, body bytes)."""
        data = body.encode() if isinstance(body, str) else body
        req = urllib.request.Request(self.url + path, data=data, method=method)
        for k, v in (headers or {}).items():
            req.add_header(k, v)
        try:
            with urllib.request.urlopen(req, timeout=scaled(timeout)) as resp:
                return resp.status, {k.lower(): v for k, v in resp.headers.items()}, resp.read()
        except urllib.error.HTTPError as e:
            body = e.read()
            e.close()
            return e.code, {k.lower(): v for k, v in e.headers.items()}, body

    def json(self, method, path, body=None, headers=None, timeout=90):
        status, hdrs, raw = self.request(method, path, body, headers, timeout)
        try:
            doc = json.loads(raw) if raw else None
        except ValueError:
            doc = raw
        return status, hdrs, doc

    def submit_csv(self, csv, query="", headers=None):
        h = {"Content-Type": "text/csv"}
        h.update(headers or {})
        return self.json("POST", "/v1/jobs" + (("?" + query) if query else ""), csv, h)

    def submit_spec(self, spec, headers=None):
        h = {"Content-Type": "application/json"}
        h.update(headers or {})
        return self.json("POST", "/v1/jobs", json.dumps(spec), h)

    def wait_job(self, job_id, timeout=60, headers=None):
        deadline = time.time() + scaled(timeout)
        while True:
            left = max(0.0, deadline - time.time())
            status, hdrs, doc = self.json("GET", "/v1/jobs/%s?wait=%d" % (job_id, min(60, max(1, int(left)))),
                                          headers=headers)
            if status != 200:
                raise AssertionError("GET job %s: %s %s" % (job_id, status, doc))
            if doc["status"] in ("succeeded", "failed", "cancelled") or time.time() >= deadline:
                return doc
            if "retry-after" in hdrs:  # too many long polls at once: answered without waiting
                time.sleep(float(hdrs["retry-after"]))

    def wait_ready(self, timeout=10):
        deadline = time.time() + scaled(timeout)
        while time.time() < deadline:
            try:
                if self.request("GET", "/readyz", timeout=2)[0] == 200:
                    return True
            except OSError:
                pass
            time.sleep(0.05)
        return False


def small_csv(samples=600, seed=1):
    return gen_data.closed_loop_csv(samples=samples, seed=seed)


class ServiceTest(unittest.TestCase):
    """Base class: one server per test class (args in SERVER_ARGS)."""

    SERVER_ARGS = ("--workers", "2")
    SERVER_ENV = None

    @classmethod
    def setUpClass(cls):
        cls.server = Server(args=cls.SERVER_ARGS, env=cls.SERVER_ENV).start()

    @classmethod
    def tearDownClass(cls):
        server = cls.server
        try:
            code = server.stop()
            if code != 0:
                raise AssertionError("server exited %s; log:\n%s" % (code, server.log()[-4000:]))
        finally:
            server.cleanup()

    def succeeded(self, response, timeout=60):
        """The status of the job a submission (`submit_*`'s answer) created,
        once it ended: accepted (202), succeeded, at stage done."""
        code, _, doc = response
        self.assertEqual(code, 202, doc)
        done = self.server.wait_job(doc["id"], timeout=timeout)
        self.assertEqual(done["status"], "succeeded", done)
        self.assertEqual(done["stage"], "done", done)
        return done

    def assertProblem(self, response, status, text=None):
        code, headers, doc = response
        self.assertEqual(code, status, doc)
        self.assertTrue(headers.get("content-type", "").startswith("application/problem+json"), headers)
        self.assertIsInstance(doc, dict)
        for key in ("type", "title", "status", "detail"):
            self.assertIn(key, doc)
        self.assertEqual(doc["status"], status)
        self.assertTrue(headers.get("x-request-id"))
        if text is not None:
            blob = json.dumps(doc).lower()
            self.assertIn(text.lower(), blob, doc)
        return doc


def main():
    unittest.main(verbosity=2)
