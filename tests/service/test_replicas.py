"""Several loopid-server replicas on one PostgreSQL database, real
processes: a throwaway cluster of its own (scripts/pg-cluster.sh, so that
restarting it disturbs no other test), replicas on random loopback ports.

- two replicas starting at once on an empty database migrate once;
- one idempotency key sent to two replicas at once creates one job;
- scripts/replicas.sh starts three replicas that share one queue;
- a job submitted on A and long-polled on B returns as soon as it ends
  (LISTEN/NOTIFY), not at B's next 5 s re-read; a DELETE on B of a job
  running on A cancels it at once, not at A's next lease renewal;
- kill -9 of the replica running a job: another finishes it after the lease
  expires, attempt 2, exactly one result row;
- a replica whose heartbeats stop (SIGSTOP) loses its lease; when it
  resumes, its late end is refused by the token;
- PostgreSQL restarted during a load run over two replicas: /readyz goes
  false then true, every accepted job finishes, and no 5xx but 503 with
  Retry-After is answered."""

import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import unittest
import urllib.error
import urllib.request

from service_common import ROOT, Server, gen_data, scaled, server_binary, small_csv

SCRIPT = os.path.join(ROOT, "scripts", "pg-cluster.sh")
# A job of several seconds (the ARX regression of markov_order 900 on
# 200 000 samples), cancellable every 2048 samples.
LONG_QUERY = "method=ocid&markov_order=900&diagnose=false"
_long = None


def long_csv():
    global _long
    if _long is None:
        _long = gen_data.closed_loop_csv(200000, seed=5)
    return _long


def psql(url, sql):
    p = subprocess.run(["psql", "-qAt", "-v", "ON_ERROR_STOP=1", url, "-c", sql], capture_output=True, text=True)
    if p.returncode != 0:
        raise AssertionError("psql %s: %s" % (sql, p.stderr))
    return p.stdout.strip()


def wait_for(predicate, timeout, what):
    deadline = time.time() + scaled(timeout)
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError("not within %s s: %s" % (timeout, what))


def wait_through_503(server, job_id, timeout):
    """Waits for the job's end as a client should: a 503 with Retry-After
    (a pooled connection that the restart closed is found out on its first
    use) is retried after it; anything else but 200 fails."""
    deadline = time.time() + scaled(timeout)
    while time.time() < deadline:
        code, headers, doc = server.json("GET", "/v1/jobs/%s?wait=30" % job_id)
        if code == 503 and headers.get("retry-after"):
            time.sleep(float(headers["retry-after"]))
            continue
        if code != 200:
            raise AssertionError("GET job %s: %s %s" % (job_id, code, doc))
        if doc["status"] in ("succeeded", "failed", "cancelled"):
            return doc
    raise AssertionError("job %s did not end within %s s" % (job_id, timeout))


class Replicas(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = tempfile.mkdtemp(prefix="loopid-replicas-")
        cls.pg_dir = os.path.join(cls.dir, "pg")
        p = subprocess.run(["bash", SCRIPT, "start", "--fresh", cls.pg_dir], capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError("pg-cluster.sh start failed: %s" % p.stderr)
        cls.base = p.stdout.strip().splitlines()[-1]
        cls.count = 0

    @classmethod
    def tearDownClass(cls):
        subprocess.run(["bash", SCRIPT, "stop", cls.pg_dir], capture_output=True)
        shutil.rmtree(cls.dir, ignore_errors=True)

    def setUp(self):
        type(self).count += 1
        name = "replicas_%d_%d" % (os.getpid(), self.count)
        psql(self.base, "CREATE DATABASE %s" % name)
        self.url = self.base.rsplit("/", 1)[0] + "/" + name
        self.servers = []

    def tearDown(self):
        for s in self.servers:
            if s.proc is not None:
                try:
                    s.proc.send_signal(signal.SIGCONT)
                except OSError:
                    pass
            s.cleanup()

    def replica(self, *args, start=True):
        s = Server(store=self.url, args=("--workers", "1") + args)
        self.servers.append(s)
        return s.start() if start else s

    def test_two_replicas_starting_at_once_migrate_once(self):
        a, b = self.replica(start=False), self.replica(start=False)
        threads = [threading.Thread(target=s.start) for s in (a, b)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        self.assertTrue(a.url and b.url)
        self.assertEqual(psql(self.url, "SELECT count(*), count(DISTINCT applied_by) FROM loopid_schema"), "1|1")
        migrated = [s for s in (a, b) if any(l.get("msg") == "PostgreSQL store migrated" for l in s.log_lines())]
        self.assertEqual(len(migrated), 1, "exactly one replica applies the migration")
        for s in (a, b):
            self.assertEqual(s.json("GET", "/readyz")[0], 200)

    def test_one_idempotency_key_sent_to_two_replicas_at_once_creates_one_job(self):
        import concurrent.futures
        a, b = self.replica(), self.replica()
        csv = small_csv(400, seed=21)
        key = {"Idempotency-Key": "two-replicas"}
        with concurrent.futures.ThreadPoolExecutor(8) as pool:
            answers = list(pool.map(lambda i: (a, b)[i % 2].submit_csv(csv, "method=ocid", key), range(8)))
        codes = sorted(x[0] for x in answers)
        self.assertEqual(codes.count(202), 1, codes)
        self.assertTrue(all(c in (200, 202) for c in codes), codes)
        self.assertEqual(len({x[2]["id"] for x in answers}), 1)
        self.assertEqual(psql(self.url, "SELECT count(*) FROM jobs WHERE idempotency_key = 'two-replicas'"), "1")
        self.assertEqual(b.wait_job(answers[0][2]["id"], 30)["status"], "succeeded")

    def test_replicas_script_starts_three_that_share_one_queue(self):
        d = os.path.join(self.dir, "script-%d" % self.count)
        p = subprocess.run(["bash", os.path.join(ROOT, "scripts", "replicas.sh"), "--dir", d, "--store", self.url],
                           capture_output=True, text=True, timeout=scaled(120),
                           env=dict(os.environ, LOOPID_SERVER=server_binary()))
        try:
            self.assertEqual(p.returncode, 0, p.stderr)
            urls = p.stdout.split()
            self.assertEqual(len(urls), 3, p.stdout)
            one, two, three = (Server(store=self.url) for _ in range(3))
            for s, u in zip((one, two, three), urls):
                s.url = u
            code, _, job = one.submit_csv(small_csv(seed=22), "method=ocid")
            self.assertEqual(code, 202, job)
            self.assertEqual(two.wait_job(job["id"], 60)["status"], "succeeded")
            self.assertEqual(three.json("GET", "/v1/jobs/%s/result" % job["id"])[0], 200)
        finally:
            q = subprocess.run(["bash", os.path.join(ROOT, "scripts", "replicas.sh"), "stop", d],
                               capture_output=True, text=True, timeout=scaled(120))
        self.assertEqual(q.returncode, 0, q.stderr)

    def test_wait_on_another_replica_returns_when_the_job_ends(self):
        a = self.replica()
        # Three rounds: without the notification B answers at its next
        # re-read, up to 5 s later, and three answers under 1 s would be
        # chance (< 1 %).
        for seed in (5, 6, 7):
            code, _, job = a.submit_csv(gen_data.closed_loop_csv(200000, seed=seed), "method=ocid&markov_order=400")
            self.assertEqual(code, 202, job)
            wait_for(lambda: a.json("GET", "/v1/jobs/" + job["id"])[2]["status"] == "running", 30, "running on A")
            # B starts after A claimed the job, with the queue empty: B never
            # runs it, and learns of its end only from the database.
            b = self.replica()
            code, _, doc = b.json("GET", "/v1/jobs/%s?wait=60" % job["id"], timeout=90)
            returned = time.time()
            self.assertEqual((code, doc["status"]), (200, "succeeded"), doc)
            ended = psql(self.url, "SELECT finished_at FROM jobs WHERE id = '%s'" % job["id"])
            lag = returned - int(ended) / 1000.0
            self.assertLess(lag, 1.0, "B answered %.3f s after the job ended" % lag)
            self.assertEqual(b.json("GET", "/v1/jobs/%s/result" % job["id"])[0], 200)
            self.assertEqual(b.stop(), 0)

    def test_delete_on_another_replica_cancels_the_running_job_at_once(self):
        # Lease 30 s: A's own renewal, which would also see the request,
        # comes only every 10 s.
        a = self.replica("--lease", "30")
        code, _, job = a.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202, job)
        wait_for(lambda: a.json("GET", "/v1/jobs/" + job["id"])[2]["status"] == "running", 30, "running on A")
        b = self.replica()
        time.sleep(0.5)  # past A's first renewal after the claim
        t0 = time.time()
        code, _, doc = b.json("DELETE", "/v1/jobs/" + job["id"])
        self.assertEqual(code, 202, doc)
        done = b.wait_job(job["id"], 30)
        self.assertEqual(done["status"], "cancelled", done)
        # The job's checkpoints come every 2048 samples of the regression.
        self.assertLess(time.time() - t0, 3.0)

    def test_kill9_of_the_running_replica_another_finishes_it(self):
        # Lease 5 s (renewed every 1.7 s): a keeper starved by a loaded machine
        # must not lose its own job's lease.
        a = self.replica("--lease", "5")
        b = self.replica("--lease", "5")
        # Whichever replica claims it is killed (the lease owner names its pid).
        code, _, job = a.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202, job)
        wait_for(lambda: a.json("GET", "/v1/jobs/" + job["id"])[2]["status"] == "running", 30, "running")
        owner = psql(self.url, "SELECT lease_owner FROM jobs WHERE id = '%s'" % job["id"])  # host:pid:tag/wN
        victim, other = (a, b) if ":%d:" % a.proc.pid in owner else (b, a)
        self.assertIn(":%d:" % victim.proc.pid, owner)
        victim.kill9()
        done = other.wait_job(job["id"], 120)
        self.assertEqual((done["status"], done["attempt"]), ("succeeded", 2), done)
        self.assertEqual(psql(self.url, "SELECT count(*) FROM results WHERE job_id = '%s'" % job["id"]), "1")
        requeued = [l for l in other.log_lines() if l.get("job_id") == job["id"] and "re-queued" in l.get("msg", "")]
        self.assertTrue(requeued and requeued[0]["reason"] == "lease_expired", requeued)

    def test_stopped_replica_loses_its_lease_and_its_late_end_is_refused(self):
        a = self.replica("--lease", "5")
        code, _, job = a.submit_csv(long_csv(), LONG_QUERY)
        self.assertEqual(code, 202, job)
        wait_for(lambda: a.json("GET", "/v1/jobs/" + job["id"])[2]["status"] == "running", 30, "running on A")
        token = psql(self.url, "SELECT lease_token FROM jobs WHERE id = '%s'" % job["id"])
        a.proc.send_signal(signal.SIGSTOP)
        b = self.replica("--lease", "5")
        done = b.wait_job(job["id"], 120)
        self.assertEqual((done["status"], done["attempt"]), ("succeeded", 2), done)
        self.assertNotEqual(psql(self.url, "SELECT COALESCE(lease_token, '') FROM jobs WHERE id = '%s'" % job["id"]),
                            token)
        a.proc.send_signal(signal.SIGCONT)
        # A resumes: its heartbeat (or its finish) names the old token and is refused.
        wait_for(lambda: any("lease lost" in l.get("msg", "") and l.get("job_id") == job["id"]
                             for l in a.log_lines()), 60, "A notices the lost lease")
        wait_for(lambda: [l for l in a.log_lines() if l.get("msg") == "job ended" and l.get("job_id") == job["id"]],
                 60, "A's attempt ends")
        ended = [l for l in a.log_lines() if l.get("msg") == "job ended" and l.get("job_id") == job["id"]]
        self.assertEqual(ended[0]["outcome"], "lease_lost", ended)
        self.assertEqual(psql(self.url, "SELECT count(*) FROM results WHERE job_id = '%s'" % job["id"]), "1")
        self.assertEqual(b.json("GET", "/v1/jobs/" + job["id"])[2]["attempt"], 2)

    def test_postgresql_restart_during_load(self):
        a = self.replica("--lease", "5")
        b = self.replica("--lease", "5")
        csv = small_csv(seed=3)
        accepted, statuses, lock = [], [], threading.Lock()
        stop = threading.Event()

        def client(server, n):
            for i in range(n):
                req = urllib.request.Request(server.url + "/v1/jobs", data=csv.encode(), method="POST",
                                             headers={"Content-Type": "text/csv"})
                try:
                    with urllib.request.urlopen(req, timeout=30) as r:
                        doc = json.loads(r.read())
                        with lock:
                            statuses.append((r.status, None))
                            accepted.append(doc["id"])
                except urllib.error.HTTPError as e:
                    with lock:
                        statuses.append((e.code, e.headers.get("Retry-After")))
                    e.read()
                    if e.code == 503:
                        time.sleep(float(e.headers.get("Retry-After") or 1))
                except (urllib.error.URLError, ConnectionError) as e:
                    with lock:
                        statuses.append((0, str(e)))
                time.sleep(0.02)
                if stop.is_set():
                    return

        ready_seen = []

        def probe():
            while not stop.is_set():
                ready_seen.append(a.json("GET", "/readyz", timeout=10)[0])
                time.sleep(0.05)

        threads = [threading.Thread(target=client, args=(s, 60)) for s in (a, b, a, b)]
        threads.append(threading.Thread(target=probe))
        for t in threads:
            t.start()
        time.sleep(1.0)
        p = subprocess.run(["bash", SCRIPT, "stop", self.pg_dir], capture_output=True, text=True)
        self.assertEqual(p.returncode, 0, p.stderr)
        time.sleep(2.0)
        p = subprocess.run(["bash", SCRIPT, "start", self.pg_dir], capture_output=True, text=True)
        self.assertEqual(p.returncode, 0, p.stderr)
        for t in threads[:-1]:
            t.join(timeout=scaled(180))
        wait_for(lambda: a.json("GET", "/readyz")[0] == 200 and b.json("GET", "/readyz")[0] == 200, 30, "ready again")
        stop.set()
        threads[-1].join()
        # /readyz: true, then false during the outage, then true again.
        self.assertEqual(ready_seen[0], 200)
        self.assertIn(503, ready_seen)
        self.assertEqual(ready_seen[-1], 200)
        bad = [s for s in statuses if s[0] >= 500 and not (s[0] == 503 and s[1])]
        self.assertEqual(bad, [], "5xx other than 503 with Retry-After")
        self.assertGreater(len(accepted), 20)
        for job_id in accepted:
            done = wait_through_503(a, job_id, 120)
            self.assertEqual(done["status"], "succeeded", done)
        # Every job in the database was accepted (none stored behind a 503).
        self.assertEqual(psql(self.url, "SELECT count(*) FROM jobs"), str(len(accepted)))
        ids = ",".join("'%s'" % j for j in accepted)
        self.assertEqual(psql(self.url, "SELECT count(*) FROM results WHERE job_id IN (%s)" % ids), str(len(accepted)))
        self.assertEqual(psql(self.url, "SELECT count(*) FROM jobs WHERE state <> 'succeeded'"), "0")


if __name__ == "__main__":
    unittest.main(verbosity=2)
