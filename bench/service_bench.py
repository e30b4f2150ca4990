#!/usr/bin/env python3
"""Service overhead and small-job throughput against a running loopid-server
(standard library only; used by bench/run.sh).

usage: service_bench.py URL JOB.csv SMALL.csv CORE_MS [SECONDS] [CONCURRENCY]

1. Latency of one job (JOB.csv, method ocid, markov_order 20): POST the CSV,
   long-poll GET /v1/jobs/ID?wait=60 until it ends; best of 5. The overhead is
   that latency minus CORE_MS (bench_core's identify time on the same file:
   the HTTP, parse, JSON and store time the service adds). The job's own
   timings_ms (parse, identify, total) are printed too.
2. Throughput: CONCURRENCY client threads (default 8) submit SMALL.csv and wait
   for each job, for SECONDS (default 10); prints jobs per second and latency
   percentiles.
"""
import concurrent.futures
import http.client
import json
import sys
import time
import urllib.parse


def run_job(host, port, body, query="method=ocid&markov_order=20"):
    conn = http.client.HTTPConnection(host, port, timeout=120)
    t0 = time.perf_counter()
    conn.request("POST", "/v1/jobs?" + query, body=body, headers={"Content-Type": "text/csv"})
    resp = conn.getresponse()
    job = json.loads(resp.read())
    if resp.status != 202:
        raise RuntimeError("submit: HTTP %d %s" % (resp.status, job))
    while job["status"] not in ("succeeded", "failed", "cancelled"):
        conn.request("GET", "/v1/jobs/%s?wait=60" % job["id"])
        resp = conn.getresponse()
        job = json.loads(resp.read())
    elapsed = time.perf_counter() - t0
    conn.close()
    if job["status"] != "succeeded":
        raise RuntimeError("job %s: %s" % (job["id"], job.get("error") or job["status"]))
    return elapsed, job


def main():
    url, job_csv, small_csv, core_ms = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    seconds = float(sys.argv[5]) if len(sys.argv) > 5 else 10.0
    conc = int(sys.argv[6]) if len(sys.argv) > 6 else 8
    u = urllib.parse.urlparse(url)
    host, port = u.hostname, u.port
    body = open(job_csv, "rb").read()
    small = open(small_csv, "rb").read()

    run_job(host, port, body)  # warm-up
    best, best_job = None, None
    for _ in range(5):
        elapsed, job = run_job(host, port, body)
        if best is None or elapsed < best:
            best, best_job = elapsed, job
    t = best_job.get("result", {}).get("timings_ms", {})
    lat_ms = best * 1e3
    overhead = lat_ms - core_ms
    limit = max(0.1 * core_ms, 5.0)
    print("1e4-sample job: end-to-end %.1f ms (best of 5), core identify %.1f ms (bench_core), overhead %.1f ms "
          "(target <= max(10 %% of core, 5 ms) = %.1f ms: %s); the job's own timings: parse %s ms, identify %s ms, "
          "total %s ms" % (lat_ms, core_ms, overhead, limit, "met" if overhead <= limit else "not met",
                           t.get("parse", "?"), t.get("identify", "?"), t.get("total", "?")))

    latencies = []
    stop = time.perf_counter() + seconds

    def client():
        mine = []
        while time.perf_counter() < stop:
            elapsed, _ = run_job(host, port, small)
            mine.append(elapsed)
        return mine

    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(conc) as pool:
        for f in [pool.submit(client) for _ in range(conc)]:
            latencies.extend(f.result())
    wall = time.perf_counter() - t0
    latencies.sort()
    pct = lambda p: latencies[min(len(latencies) - 1, int(p * len(latencies)))] * 1e3
    print("small jobs (%d samples) at concurrency %d for %.0f s: %d jobs, %.1f jobs/s, latency p50 %.0f ms, "
          "p90 %.0f ms, p99 %.0f ms" % (small.count(b"\n") - 1, conc, seconds, len(latencies),
                                        len(latencies) / wall, pct(0.5), pct(0.9), pct(0.99)))


if __name__ == "__main__":
    main()
