"""Job and process life cycle: cancellation of queued and running jobs,
timeouts, restart persistence, kill -9 recovery (attempt 2), SIGTERM
drain and re-queue, start-up failures."""

import os
import shutil
import socket
import subprocess
import tempfile
import time
import unittest

from service_common import (STORE, Server, ServiceTest, check_raw, gen_data, main, scaled, server_binary, small_csv,
                            sqlite_only)

# A job that takes several seconds (markov_order 600 on 200 000 samples:
# ~25 s alone on one core) and passes a cancellation checkpoint every
# 2048 samples of the regression.
LONG_SAMPLES = 200000
LONG_QUERY = "method=ocid&markov_order=1800&diagnose=false"
_long_csv = None


def long_csv():
    global _long_csv
    if _long_csv is None:
        _long_csv = gen_data.closed_loop_csv(LONG_SAMPLES, seed=5)
    return _long_csv


def wait_for_state(server, job_id, states, timeout=30, headers=None):
    deadline = time.time() + scaled(timeout)
    while time.time() < deadline:
        code, _, doc = server.json("GET", "/v1/jobs/" + job_id, headers=headers)
        if code == 200 and doc["status"] in states:
            return doc
        time.sleep(0.05)
    raise AssertionError("job %s not in %s after %s s: %s" % (job_id, states, timeout, doc))


class Lifecycle(unittest.TestCase):
    assertProblem = ServiceTest.assertProblem

    def setUp(self):
        self.dir = tempfile.mkdtemp(prefix="loopid-life-")
        self.servers = []

    def tearDown(self):
        for s in self.servers:
            s.cleanup()
        shutil.rmtree(self.dir, ignore_errors=True)

    def server(self, *args, db=None):
        s = Server(workdir=self.dir, db=db or os.path.join(self.dir, "store", "loopid.db"), args=args)
        self.servers.append(s)
        return s.start()

    def test_cancel_running_and_queued(self):
        s = self.server("--workers", "1")
        code, _, running = s.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202, running)
        code, _, queued = s.submit_csv(small_csv(), "method=ocid")
        self.assertEqual(code, 202)
        wait_for_state(s, running["id"], ("running",))
        # The queued job (one worker, busy) is cancelled at once.
        code, _, doc = s.json("DELETE", "/v1/jobs/" + queued["id"])
        self.assertEqual(code, 202, doc)
        self.assertEqual(doc["status"], "cancelled")
        self.assertEqual(doc["error"]["type"], "urn:loopid:problem:cancelled")
        # The running one at its next checkpoint.
        t0 = time.time()
        code, _, doc = s.json("DELETE", "/v1/jobs/" + running["id"])
        self.assertEqual(code, 202, doc)
        self.assertIn(doc["status"], ("running", "cancelled"))
        done = s.wait_job(running["id"], 20)
        self.assertEqual(done["status"], "cancelled", done)
        self.assertLess(time.time() - t0, 15)
        self.assertIsNotNone(done["finished_at"])
        # Cancelling again is a no-op; the result is a 409 problem.
        self.assertEqual(s.json("DELETE", "/v1/jobs/" + running["id"])[0], 202)
        code, _, doc = s.json("GET", "/v1/jobs/%s/result" % running["id"])
        self.assertEqual(code, 409)
        self.assertEqual(doc["job_status"], "cancelled")
        self.assertEqual(s.stop(), 0)

    def test_timeout(self):
        s = self.server("--workers", "1")
        code, _, job = s.submit_csv(long_csv(), LONG_QUERY + "&timeout_s=1")
        self.assertEqual(code, 202, job)
        self.assertEqual(job["timeout_s"], 1)
        done = s.wait_job(job["id"], 30)
        self.assertEqual(done["status"], "failed", done)
        self.assertEqual(done["error"]["type"], "urn:loopid:problem:timeout")
        self.assertIn("timeout", done["error"]["detail"])
        self.assertEqual(s.stop(), 0)

    def test_wait_blocks_until_done_and_returns_at_deadline(self):
        s = self.server("--workers", "1")
        code, _, job = s.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202)
        wait_for_state(s, job["id"], ("running",))
        t0 = time.time()
        code, _, doc = s.json("GET", "/v1/jobs/%s?wait=1.5" % job["id"])
        waited = time.time() - t0
        self.assertEqual(code, 200)
        self.assertEqual(doc["status"], "running")
        self.assertGreater(waited, 1.2)
        self.assertLess(waited, 10)
        self.assertGreater(doc["progress"], 0.0)  # reported while running
        # A waiter is woken when the job ends (here: by cancellation).
        s.json("DELETE", "/v1/jobs/" + job["id"])
        t0 = time.time()
        code, _, doc = s.json("GET", "/v1/jobs/%s?wait=30" % job["id"])
        self.assertEqual(doc["status"], "cancelled")
        self.assertLess(time.time() - t0, 15)
        self.assertEqual(s.stop(), 0)

    def test_long_polls_are_capped(self):
        import concurrent.futures
        # At most 3 long polls at once; the per-client connection cap (3 of 4
        # threads by default) is raised so that all five polls reach the server.
        s = self.server("--workers", "1", "--http-threads", "4", "--max-client-connections", "8")
        code, _, job = s.submit_csv(long_csv(), LONG_QUERY)
        wait_for_state(s, job["id"], ("running",))

        def poll(_):
            t0 = time.time()
            code, headers, doc = s.json("GET", "/v1/jobs/%s?wait=2" % job["id"])
            return code, "retry-after" in headers, time.time() - t0

        with concurrent.futures.ThreadPoolExecutor(5) as pool:
            answers = list(pool.map(poll, range(5)))
        self.assertTrue(all(a[0] == 200 for a in answers), answers)
        blocked = [a for a in answers if not a[1]]
        early = [a for a in answers if a[1]]
        self.assertLessEqual(len(blocked), 3, answers)
        self.assertGreaterEqual(len(early), 2, answers)
        # Blocked polls last the whole wait; the early ones come back before them.
        self.assertTrue(all(a[2] > 1.9 for a in blocked), answers)
        if blocked:
            self.assertLess(max(a[2] for a in early), min(a[2] for a in blocked), answers)
        self.assertEqual(s.request("GET", "/livez")[0], 200)
        s.json("DELETE", "/v1/jobs/" + job["id"])
        self.assertEqual(s.wait_job(job["id"], 20)["status"], "cancelled")
        self.assertEqual(s.stop(), 0)

    def test_socket_timeouts(self):
        s = self.server("--workers", "1", "--read-timeout", "1", "--keep-alive-timeout", "1", "--http-threads", "2")

        def closed_within(sock, seconds):
            sock.settimeout(seconds)
            t0 = time.time()
            data = b""
            try:
                while True:
                    chunk = sock.recv(4096)
                    if not chunk:
                        return True, data, time.time() - t0
                    data += chunk
            except socket.timeout:
                return False, data, time.time() - t0

        # A body that never arrives (slow client): the read times out, the
        # connection closes and the thread is free again.
        stalled = []
        for _ in range(2):
            c = socket.create_connection(("127.0.0.1", s.port))
            c.sendall(b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nContent-Length: 1000\r\n\r\nt,u1")
            stalled.append(c)
        for c in stalled:
            closed, data, took = closed_within(c, 10)
            check_raw("POST", "/v1/jobs", data)  # a 408 if the server answers before closing
            self.assertTrue(closed)
            self.assertLess(took, 6)
            c.close()
        # An idle keep-alive connection is closed after --keep-alive-timeout.
        c = socket.create_connection(("127.0.0.1", s.port))
        c.sendall(b"GET /livez HTTP/1.1\r\nHost: x\r\n\r\n")
        closed, data, took = closed_within(c, 10)
        self.assertTrue(data.startswith(b"HTTP/1.1 200"), data[:100])
        check_raw("GET", "/livez", data)
        self.assertTrue(closed)
        self.assertLess(took, 6)
        c.close()
        self.assertEqual(s.request("GET", "/livez")[0], 200)
        self.assertEqual(s.stop(), 0)

    def test_restart_keeps_jobs_and_results(self):
        s = self.server("--workers", "2")
        ids = []
        for seed in range(3):
            code, _, doc = s.submit_csv(small_csv(400, seed=seed), "method=ocid",
                                        {"Idempotency-Key": "restart-%d" % seed})
            self.assertEqual(code, 202)
            ids.append(doc["id"])
        before = {i: s.wait_job(i, 30) for i in ids}
        code, _, ds = s.json("POST", "/v1/datasets", small_csv(300, seed=50), {"Content-Type": "text/csv"})
        self.assertEqual(code, 201)
        self.assertEqual(s.stop(), 0)

        s2 = self.server("--workers", "2")
        for i in ids:
            code, _, doc = s2.json("GET", "/v1/jobs/" + i)
            self.assertEqual(code, 200)
            self.assertEqual(doc["status"], before[i]["status"])
            self.assertEqual(doc["result"], before[i]["result"])
            self.assertEqual(doc["finished_at"], before[i]["finished_at"])
        code, _, page = s2.json("GET", "/v1/jobs")
        self.assertEqual([j["id"] for j in page["jobs"]], list(reversed(ids)))
        self.assertEqual(s2.json("GET", "/v1/datasets/" + ds["id"])[0], 200)
        # Idempotency keys survive too.
        code, _, again = s2.submit_csv(small_csv(400, seed=0), "method=ocid", {"Idempotency-Key": "restart-0"})
        self.assertEqual((code, again["id"]), (200, ids[0]))
        self.assertEqual(s2.stop(), 0)

    def test_full_sync_store_keeps_uploads_across_restart(self):
        # With --store-sync full every acceptance and end is fsynced; a job
        # still queued at shutdown runs after the restart from the stored
        # spec and its stored upload (not the parsed copy handed over in memory).
        s = self.server("--workers", "1", "--store-sync", "full")
        code, _, running = s.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202)
        code, _, queued = s.submit_csv(small_csv(3000, seed=8), "method=ocid&markov_order=10")
        self.assertEqual(code, 202)
        wait_for_state(s, running["id"], ("running",))
        s.kill9()
        s2 = self.server("--workers", "1", "--store-sync", "full")
        s2.json("DELETE", "/v1/jobs/" + running["id"])  # the re-queued long job would run first
        done = s2.wait_job(queued["id"], 60)
        self.assertEqual((done["status"], done["attempt"]), ("succeeded", 1), done)
        reparsed = [l for l in s2.log_lines() if l.get("job_id") == queued["id"] and l["msg"] == "job ended"]
        self.assertTrue(reparsed and reparsed[0]["phases_ms"].get("reparsed"), reparsed)
        self.assertEqual(s2.stop(), 0)

    @sqlite_only("a restarted server re-queues the running jobs of the store it owns at once; on PostgreSQL "
                 "another replica re-queues them when their lease expires (test_replicas.py)")
    def test_kill9_mid_job_is_rescued_with_attempt_2(self):
        s = self.server("--workers", "1")
        # A job long enough to be killed mid-run, short enough to finish again.
        code, _, job = s.submit_csv(gen_data.closed_loop_csv(200000, seed=6), "method=ocid&markov_order=200")
        self.assertEqual(code, 202)
        code, _, queued = s.submit_csv(small_csv(), "method=ocid")
        wait_for_state(s, job["id"], ("running",))
        s.kill9()

        s2 = self.server("--workers", "1")
        code, _, doc = s2.json("GET", "/v1/jobs/" + job["id"])
        self.assertEqual(code, 200)
        self.assertIn(doc["status"], ("queued", "running", "succeeded"))
        self.assertEqual(doc["attempt"], 2)
        done = s2.wait_job(job["id"], 90)
        self.assertEqual(done["status"], "succeeded", done)
        self.assertEqual(done["attempt"], 2)
        other = s2.wait_job(queued["id"], 30)
        self.assertEqual((other["status"], other["attempt"]), ("succeeded", 1))
        _, _, raw = s2.request("GET", "/metrics")
        self.assertIn("loopid_jobs_rescued_total 1", raw.decode())
        logs = [l for l in s2.log_lines() if l.get("job_id") == job["id"]]
        requeued = [l for l in logs if "re-queued" in l["msg"]]
        self.assertTrue(requeued, logs)
        self.assertTrue(requeued[0]["request_id"].startswith("req_"), requeued)
        self.assertTrue(all(l.get("request_id") == requeued[0]["request_id"] for l in logs if l["msg"].startswith("job ")),
                        logs)
        self.assertEqual(s2.stop(), 0)

    def test_sigterm_drains_then_requeues(self):
        import signal
        s = self.server("--workers", "1", "--drain-timeout", "3")
        code, _, job = s.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202)
        wait_for_state(s, job["id"], ("running",))
        t0 = time.time()
        s.proc.send_signal(signal.SIGTERM)
        time.sleep(0.5)
        # While draining: not ready, no new jobs, status still answered.
        self.assertProblem(s.json("GET", "/readyz"), 503)
        resp = s.submit_csv(small_csv(), "method=ocid")
        self.assertProblem(resp, 503, "shutting down")
        self.assertTrue(resp[1].get("retry-after"))
        self.assertEqual(s.json("GET", "/v1/jobs/" + job["id"])[2]["status"], "running")
        self.assertEqual(s.stop(), 0)
        self.assertLess(time.time() - t0, 15)
        s2 = self.server("--workers", "1")
        code, _, doc = s2.json("GET", "/v1/jobs/" + job["id"])
        self.assertIn(doc["status"], ("queued", "running"))
        self.assertEqual(doc["attempt"], 2)
        s2.json("DELETE", "/v1/jobs/" + job["id"])
        self.assertEqual(s2.wait_job(job["id"], 20)["status"], "cancelled")
        self.assertEqual(s2.stop(), 0)

    def test_sigterm_lets_short_jobs_finish(self):
        # The drain timeout is the job's budget, not the subject: it scales with the server's speed.
        # (90 s scaled: a loaded machine ran a 30 s budget out once.)
        s = self.server("--workers", "1", "--drain-timeout", str(int(scaled(90))))
        code, _, job = s.submit_csv(gen_data.closed_loop_csv(100000, seed=8), "method=ocid&markov_order=100")
        self.assertEqual(code, 202)
        wait_for_state(s, job["id"], ("running", "succeeded"))
        self.assertEqual(s.stop(), 0)
        s2 = self.server("--workers", "1")
        code, _, doc = s2.json("GET", "/v1/jobs/" + job["id"])
        self.assertEqual((doc["status"], doc["attempt"]), ("succeeded", 1))
        self.assertEqual(s2.stop(), 0)

    def run_server_expect_failure(self, args, env=None):
        e = dict(os.environ)
        e.update(env or {})
        p = subprocess.run([server_binary()] + args, capture_output=True, text=True, timeout=scaled(20), cwd=self.dir, env=e)
        self.assertNotEqual(p.returncode, 0, p)
        self.assertNotIn("listening on", p.stdout)
        return p.stderr

    def test_startup_failures(self):
        with socket.socket() as busy:
            busy.bind(("127.0.0.1", 0))
            busy.listen(1)
            port = busy.getsockname()[1]
            err = self.run_server_expect_failure(["--listen", "127.0.0.1:%d" % port,
                                                  "--store", "sqlite:" + os.path.join(self.dir, "a.db")])
            self.assertIn("cannot listen", err)
        err = self.run_server_expect_failure(["--listen", "127.0.0.1:0", "--store", "mysql://x"])
        self.assertIn("store", err)
        err = self.run_server_expect_failure(["--listen", "127.0.0.1:0", "--store", "sqlite:/proc/no/such/dir/x.db"])
        self.assertIn("store", err)
        err = self.run_server_expect_failure(["--listen", "nonsense"])
        self.assertIn("--listen", err)
        err = self.run_server_expect_failure(["--workers", "zero"])
        self.assertIn("--workers", err)
        err = self.run_server_expect_failure(["--store-sync", "sometimes"])
        self.assertIn("--store-sync", err)
        err = self.run_server_expect_failure(["--bogus-flag"])
        self.assertIn("--bogus-flag", err)
        err = self.run_server_expect_failure(["--listen", "127.0.0.1:0", "--api-keys", "/no/such/keys"])
        self.assertIn("/no/such/keys", err)
        err = self.run_server_expect_failure([], env={"LOOPID_LISTEN": "127.0.0.1:99999"})
        self.assertIn("LOOPID_LISTEN", err)
        if STORE != "sqlite":
            return  # the rest is about the SQLite file
        # Two servers on one SQLite file: the second refuses.
        db = os.path.join(self.dir, "shared", "loopid.db")
        first = self.server("--workers", "1", db=db)
        err = self.run_server_expect_failure(["--listen", "127.0.0.1:0", "--store", "sqlite:" + db])
        self.assertIn("in use", err)
        self.assertEqual(first.stop(), 0)

    def test_env_configuration_and_default_store_dir(self):
        env = dict(os.environ, LOOPID_LISTEN="127.0.0.1:0", LOOPID_WORKERS="1")
        env.pop("LOOPID_STORE", None)
        p = subprocess.Popen([server_binary()], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=self.dir, env=env)
        try:
            line = p.stdout.readline().decode()
            self.assertTrue(line.startswith("listening on http://127.0.0.1:"), line)
            self.assertTrue(os.path.exists(os.path.join(self.dir, "loopid-data", "loopid.db")))
        finally:
            p.terminate()
            self.assertEqual(p.wait(timeout=scaled(30)), 0)
            p.stdout.close()


if __name__ == "__main__":
    main()
