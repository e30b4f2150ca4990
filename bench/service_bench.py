#!/usr/bin/env python3
"""Service overhead and small-job throughput against a running loopid-server
(standard library only; used by bench/run.sh).

usage: service_bench.py URL JOB.csv SMALL.csv CORE_MS [SECONDS] [CONCURRENCY]

1. Overhead of one job (JOB.csv, method ocid, markov_order 20): POST the CSV,
   long-poll GET /v1/jobs/ID?wait=60 until it ends. The overhead is the
   client's latency (POST sent to the last byte of the final status
   received; the client's own JSON decode of it, ~2 ms for the 147 kB
   result of a 1e4 job in CPython, is printed apart) minus the job's own
   timings_ms.total (api::run_job: identification, refinement, validation and
   the diagnosis when it runs), i.e. HTTP, CSV parse, JSON, store, worker
   hand-off and long-poll wake-up; best and median of REPEATS runs (env,
   default 7). Measured for the default job and for a lean one
   (refine=off&diagnose=false), whose core time is a few ms. The target is
   max(10 % of the core, 5 ms) with CORE_MS (bench_core's identify time on
   the same file) as the core of the default job and timings_ms.total as the
   core of the lean one.
2. Throughput: CONCURRENCY client threads (default 8) submit SMALL.csv and wait
   for each job, for SECONDS (default 10); jobs per second and latency
   percentiles, for the lean and for the default small job.
3. When `wrk` is installed (apt-get install wrk) and WRK is not 0: the same
   lean small jobs from wrk for SECONDS, CONCURRENCY connections with one
   thread each, every connection POSTing the CSV and long-polling its job
   until it ends (the Lua script below); jobs per second and the latency
   percentiles of the requests (POSTs and long polls together).
"""
import concurrent.futures
import http.client
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse

DEFAULT_QUERY = "method=ocid&markov_order=20"
LEAN_QUERY = DEFAULT_QUERY + "&refine=off&diagnose=false"


WRK_SCRIPT = r"""
-- One connection per wrk thread: POST the CSV, long-poll the job until it
-- ends, count it, POST again.
local csv, query, job
jobs, failed, errors = 0, 0, 0
function init(args)
  local f = assert(io.open(args[1], "rb"))
  csv = f:read("*a")
  f:close()
  query = args[2]
end
function request()
  if job then return wrk.format("GET", "/v1/jobs/" .. job .. "?wait=60") end
  return wrk.format("POST", "/v1/jobs?" .. query, {["Content-Type"] = "text/csv"}, csv)
end
function response(status, headers, body)
  if status == 202 then
    job = body:match('"id":"(job_%x+)"')
  elseif status == 200 and job then
    -- Ended once finished_at is set; the result may hold "status" keys of its own.
    if body:find('"finished_at":"', 1, true) then
      jobs = jobs + 1
      if not body:find('"error":null', 1, true) then failed = failed + 1 end
      job = nil
    end
  else
    errors = errors + 1
    job = nil
  end
end
local threads = {}
function setup(thread) table.insert(threads, thread) end
function done(summary, latency, requests)
  local n, f, e = 0, 0, 0
  for _, t in ipairs(threads) do n, f, e = n + t:get("jobs"), f + t:get("failed"), e + t:get("errors") end
  local s = summary.duration / 1e6
  io.write(string.format("wrk: %d jobs (%d not succeeded, %d HTTP errors) in %.1f s: %.1f jobs/s; " ..
                         "request latency p50 %.1f ms, p90 %.1f ms, p99 %.1f ms, max %.1f ms\n",
                         n, f, e, s, n / s, latency:percentile(50) / 1e3, latency:percentile(90) / 1e3,
                         latency:percentile(99) / 1e3, latency.max / 1e3))
end
"""


def run_wrk(url, csv_path, query, seconds, conc):
    with tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False) as f:
        f.write(WRK_SCRIPT)
        script = f.name
    try:
        out = subprocess.run(["wrk", "-t%d" % conc, "-c%d" % conc, "-d%ds" % max(1, int(seconds)), "--timeout", "60s",
                              "-s", script, url, "--", os.path.abspath(csv_path), query],
                             capture_output=True, text=True, timeout=seconds + 120)
        line = [l for l in out.stdout.splitlines() if l.startswith("wrk:")]
        return line[0] if line else "wrk failed: " + (out.stderr or out.stdout).strip()
    finally:
        os.unlink(script)


class Connection(http.client.HTTPConnection):
    """HTTPConnection with TCP_NODELAY: http.client sends a large body apart
    from its headers, which Nagle's algorithm would hold back."""

    def connect(self):
        super().connect()
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def run_job(host, port, body, query, timing=None):
    """Returns (latency s, POST-to-202 s, final job status). The latency
    ends when the final status is parsed. With a dict `timing`, also
    timing["received"]: seconds to the last byte of the final response,
    before this client decodes its JSON."""
    conn = Connection(host, port, timeout=120)
    t0 = time.perf_counter()
    conn.request("POST", "/v1/jobs?" + query, body=body, headers={"Content-Type": "text/csv"})
    resp = conn.getresponse()
    raw = resp.read()
    received = time.perf_counter() - t0
    job = json.loads(raw)
    if resp.status != 202:
        raise RuntimeError("submit: HTTP %d %s" % (resp.status, job))
    t_post = time.perf_counter() - t0
    while job["status"] not in ("succeeded", "failed", "cancelled"):
        conn.request("GET", "/v1/jobs/%s?wait=60" % job["id"])
        resp = conn.getresponse()
        raw = resp.read()
        received = time.perf_counter() - t0
        job = json.loads(raw)
        if job["status"] not in ("succeeded", "failed", "cancelled") and resp.getheader("Retry-After"):
            time.sleep(float(resp.getheader("Retry-After")))
    elapsed = time.perf_counter() - t0
    conn.close()
    if timing is not None:
        timing["received"] = received
    if job["status"] != "succeeded":
        raise RuntimeError("job %s: %s" % (job["id"], job.get("error") or job["status"]))
    return elapsed, t_post, job


def median(values):
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def overhead(host, port, body, query, repeats):
    run_job(host, port, body, query)  # warm-up
    runs = []
    for _ in range(repeats):
        timing = {}
        elapsed, t_post, job = run_job(host, port, body, query, timing)
        t = job["result"]["timings_ms"]
        runs.append({"latency": elapsed * 1e3, "post": t_post * 1e3, "total": t["total"],
                     "identify": t.get("identify", 0.0), "overhead": timing["received"] * 1e3 - t["total"],
                     "decode": (elapsed - timing["received"]) * 1e3,
                     "diagnosis": job["result"].get("diagnosis_requested")})
    return runs


def describe(name, runs, core_ms):
    best = min(runs, key=lambda r: r["overhead"])
    med = median([r["overhead"] for r in runs])
    limit = max(0.1 * core_ms, 5.0)
    print("%s: latency %.1f ms (best; median %.1f), the job's timings_ms.total %.1f ms (identify %.1f, diagnosis %s), "
          "overhead best %.1f ms / median %.1f ms of which POST-to-202 %.1f ms; target max(10 %% of %.1f ms core, 5 ms)"
          " = %.1f ms: %s; then this client decodes the final response's JSON in %.1f ms (median, not in the overhead)"
          % (name, best["latency"], median([r["latency"] for r in runs]), best["total"],
             best["identify"], "ran" if best["diagnosis"] else "off", best["overhead"], med,
             best["post"], core_ms, limit, "met" if best["overhead"] <= limit else "not met",
             median([r["decode"] for r in runs])))


def throughput(host, port, body, query, seconds, conc):
    latencies = []
    stop = time.perf_counter() + seconds

    def client():
        mine = []
        while time.perf_counter() < stop:
            elapsed, _, _ = run_job(host, port, body, query)
            mine.append(elapsed)
        return mine

    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(conc) as pool:
        for f in [pool.submit(client) for _ in range(conc)]:
            latencies.extend(f.result())
    wall = time.perf_counter() - t0
    latencies.sort()
    pct = lambda p: latencies[min(len(latencies) - 1, max(0, int(round(p * len(latencies))) - 1))] * 1e3
    return len(latencies), wall, pct


def main():
    url, job_csv, small_csv, core_ms = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    seconds = float(sys.argv[5]) if len(sys.argv) > 5 else 10.0
    conc = int(sys.argv[6]) if len(sys.argv) > 6 else 8
    repeats = int(os.environ.get("REPEATS_SERVICE", "7"))
    u = urllib.parse.urlparse(url)
    host, port = u.hostname, u.port
    body = open(job_csv, "rb").read()
    small = open(small_csv, "rb").read()
    samples = body.count(b"\n") - 1

    default_runs = overhead(host, port, body, DEFAULT_QUERY, repeats)
    describe("%d-sample job (%s)" % (samples, DEFAULT_QUERY), default_runs, core_ms)
    lean_runs = overhead(host, port, body, LEAN_QUERY, repeats)
    describe("%d-sample job (%s)" % (samples, LEAN_QUERY), lean_runs,
             min(r["total"] for r in lean_runs))

    for name, query in (("lean", LEAN_QUERY), ("default", DEFAULT_QUERY)):
        n, wall, pct = throughput(host, port, small, query, seconds, conc)
        print("small %s jobs (%d samples, %s) at concurrency %d for %.0f s: %d jobs, %.1f jobs/s, latency p50 %.0f ms, "
              "p90 %.0f ms, p99 %.0f ms" % (name, small.count(b"\n") - 1, query, conc, seconds, n, n / wall,
                                            pct(0.5), pct(0.9), pct(0.99)))
    if shutil.which("wrk") and os.environ.get("WRK", "1") != "0":
        print("small lean jobs from wrk, %d connections for %.0f s: %s" % (
            conc, seconds, run_wrk(url, small_csv, LEAN_QUERY, seconds, conc)))


if __name__ == "__main__":
    main()
