#!/usr/bin/env python3
"""Throughput of 1, 2 and 3 loopid-server replicas on one PostgreSQL
database (standard library only; docs/replicas.md has the figures).

usage: replicas_load.py [JOBS] [CONCURRENCY] [REPLICAS...]
       (defaults 2000 32 1 2 3; LOOPID_SERVER names the binary, default
       build/loopid-server)

For each replica count: a fresh database in a throwaway cluster
(scripts/pg-cluster.sh), that many servers with `--workers 1` on random
loopback ports, and CONCURRENCY client threads that spread JOBS small jobs
over the replicas round-robin (the client is the proxy), each thread on
keep-alive connections. Each thread POSTs a
600-sample closed-loop CSV (method ocid, markov_order 20, refine off, no
diagnosis, no uncertainty: a job of a few ms, so that the service, not the identification,
is measured) and long-polls the job on the next replica until it ends. A 503
or 429 is retried after its Retry-After. Printed: jobs/s, p50/p99 of the
submission and of the end-to-end latency (POST sent to final status
received), and afterwards from the database: jobs, succeeded, results, and
jobs with more than one attempt (lost or duplicated results would show
as succeeded != results or jobs != JOBS)."""

import concurrent.futures
import http.client
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "service"))

import gen_data  # noqa: E402

SCRIPT = os.path.join(ROOT, "scripts", "pg-cluster.sh")
QUERY = os.environ.get("LOAD_QUERY", "method=ocid&diagnose=false")


def psql(url, sql):
    return subprocess.run(["psql", "-qAt", url, "-c", sql], capture_output=True, text=True, check=True).stdout.strip()


def start_server(binary, url, workdir, index):
    log = open(os.path.join(workdir, "replica-%d.log" % index), "wb")
    env = {k: v for k, v in os.environ.items() if not k.startswith("LOOPID_")}
    p = subprocess.Popen([binary, "--listen", "127.0.0.1:0", "--store", url, "--workers", "1",
                          "--queue-size", "4096", "--max-jobs-per-key", "100000", "--http-threads", "48"],
                         stdout=subprocess.PIPE, stderr=log, env=env, cwd=workdir)
    line = p.stdout.readline().decode().strip()
    if not line.startswith("listening on "):
        raise RuntimeError("replica %d did not start: %r" % (index, line))
    return p, line[len("listening on "):]


class Client:
    """Keep-alive connections of one client thread, one per replica."""

    def __init__(self):
        self.connections = {}

    def request(self, method, url, body=None):
        parsed = urllib.parse.urlsplit(url)
        path = parsed.path + ("?" + parsed.query if parsed.query else "")
        while True:
            conn = self.connections.get(parsed.netloc)
            if conn is None:
                conn = self.connections[parsed.netloc] = http.client.HTTPConnection(parsed.netloc, timeout=120)
            try:
                conn.request(method, path, body=body, headers={"Content-Type": "text/csv"} if body else {})
                r = conn.getresponse()
                data = r.read()
            except (http.client.HTTPException, OSError):
                conn.close()
                del self.connections[parsed.netloc]
                time.sleep(0.1)
                continue
            if r.status in (429, 503) and r.getheader("Retry-After"):
                time.sleep(float(r.getheader("Retry-After")))
                continue
            if r.status >= 400:
                raise RuntimeError("%s %s: %d %s" % (method, url, r.status, data[:200]))
            return r.status, json.loads(data)


def percentile(values, p):
    v = sorted(values)
    return v[min(len(v) - 1, int(p / 100.0 * len(v)))] if v else float("nan")


def run(binary, base, workdir, replicas, jobs, concurrency):
    name = "load_%d_%d" % (replicas, int(time.time()))
    psql(base, "CREATE DATABASE %s" % name)
    url = base.rsplit("/", 1)[0] + "/" + name
    procs = [start_server(binary, url, workdir, i) for i in range(replicas)]
    urls = [u for _, u in procs]
    body = gen_data.closed_loop_csv(600, seed=7).encode()
    counter = iter(range(jobs))
    lock = threading.Lock()
    submit_s, total_s = [], []

    def worker():
        client = Client()
        request = client.request
        while True:
            with lock:
                i = next(counter, None)
            if i is None:
                return
            t0 = time.time()
            _, doc = request("POST", urls[i % replicas] + "/v1/jobs?" + QUERY, body)
            t1 = time.time()
            job = doc
            while job["status"] not in ("succeeded", "failed", "cancelled"):
                _, job = request("GET", urls[(i + 1) % replicas] + "/v1/jobs/%s?wait=60" % doc["id"])
            t2 = time.time()
            with lock:
                submit_s.append(t1 - t0)
                total_s.append(t2 - t0)

    # Warm-up (connections, first allocations), not counted.
    for u in urls:
        Client().request("POST", u + "/v1/jobs?" + QUERY, body)
    time.sleep(1.0)
    start = time.time()
    with concurrent.futures.ThreadPoolExecutor(concurrency) as pool:
        for f in [pool.submit(worker) for _ in range(concurrency)]:
            f.result()
    elapsed = time.time() - start
    for p, _ in procs:
        p.terminate()
    for p, _ in procs:
        p.wait(timeout=60)
    counts = psql(url, "SELECT count(*), count(*) FILTER (WHERE state = 'succeeded'), "
                       "(SELECT count(*) FROM results), count(*) FILTER (WHERE attempt > 1) FROM jobs").split("|")
    return {
        "replicas": replicas, "jobs": len(total_s), "seconds": elapsed, "jobs_per_s": len(total_s) / elapsed,
        "submit_p50_ms": 1e3 * percentile(submit_s, 50), "submit_p99_ms": 1e3 * percentile(submit_s, 99),
        "e2e_p50_ms": 1e3 * percentile(total_s, 50), "e2e_p99_ms": 1e3 * percentile(total_s, 99),
        "db_jobs": int(counts[0]), "db_succeeded": int(counts[1]), "db_results": int(counts[2]),
        "db_retried": int(counts[3]),
    }


def main():
    args = sys.argv[1:]
    jobs = int(args[0]) if args else 2000
    concurrency = int(args[1]) if len(args) > 1 else 32
    counts = [int(a) for a in args[2:]] or [1, 2, 3]
    binary = os.environ.get("LOOPID_SERVER", os.path.join(ROOT, "build", "loopid-server"))
    workdir = tempfile.mkdtemp(prefix="loopid-replicas-load-")
    pg_dir = os.path.join(workdir, "pg")
    base = subprocess.run(["bash", SCRIPT, "start", "--fresh", pg_dir], capture_output=True, text=True,
                          check=True).stdout.strip().splitlines()[-1]
    rows = []
    try:
        for n in counts:
            rows.append(run(binary, base, workdir, n, jobs, concurrency))
            r = rows[-1]
            print("%d replica(s): %d jobs in %.1f s = %.1f jobs/s; submit p50 %.1f p99 %.1f ms; end-to-end p50 %.1f "
                  "p99 %.1f ms; database: %d jobs (warm-up included), %d succeeded, %d results, %d retried"
                  % (n, r["jobs"], r["seconds"], r["jobs_per_s"], r["submit_p50_ms"], r["submit_p99_ms"],
                     r["e2e_p50_ms"], r["e2e_p99_ms"], r["db_jobs"], r["db_succeeded"], r["db_results"],
                     r["db_retried"]), flush=True)
    finally:
        subprocess.run(["bash", SCRIPT, "stop", pg_dir], capture_output=True)
    one = rows[0]["jobs_per_s"] if rows and rows[0]["replicas"] == 1 else None
    print("| replicas | jobs/s | vs 1 | submit p50 / p99 [ms] | end-to-end p50 / p99 [ms] | jobs | succeeded | results |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| %d | %.1f | %s | %.1f / %.1f | %.1f / %.1f | %d | %d | %d |"
              % (r["replicas"], r["jobs_per_s"], "%.2f" % (r["jobs_per_s"] / one) if one else "-", r["submit_p50_ms"],
                 r["submit_p99_ms"], r["e2e_p50_ms"], r["e2e_p99_ms"], r["db_jobs"], r["db_succeeded"],
                 r["db_results"]))
    ok = all(r["db_jobs"] == r["db_succeeded"] == r["db_results"] == jobs + r["replicas"] for r in rows)
    print("zero lost or duplicated results: %s" % ("yes" if ok else "NO"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
