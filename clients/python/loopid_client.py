#!/usr/bin/env python3
"""Client for the loopid HTTP API (v1), standard library only.

As a module, from a rig script:

    from loopid_client import Client
    client = Client("http://127.0.0.1:8080", api_key=None)
    job = client.submit_csv_file("run.csv", method="ocid")
    job = client.wait(job["id"], timeout=600)
    result = client.result(job["id"])
    print(result["model"]["order"], result["validation"]["fit_percent"])

As a program:

    loopid_client.py [--url URL] [--api-key KEY] submit run.csv [--method ocid] [--wait]
    loopid_client.py wait JOB_ID [--timeout S]
    loopid_client.py result JOB_ID [--out result.json]
    loopid_client.py report JOB_ID [--out report.html]
    loopid_client.py status JOB_ID | cancel JOB_ID | list [--status S]
    loopid_client.py dataset FILE.csv

URL and key default to the environment variables LOOPID_URL
(http://127.0.0.1:8080) and LOOPID_API_KEY. Exit codes: 0 success, 1 the job
failed or was cancelled, 2 bad usage or a rejected request (4xx), 3 the
server is unreachable, busy or failing (5xx), 4 waiting timed out.
"""

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid

__all__ = ["Client", "LoopidError", "TERMINAL_STATES"]

TERMINAL_STATES = ("succeeded", "failed", "cancelled")


class LoopidError(Exception):
    """A request the server answered with an error status (or could not
    be made). `problem` is the RFC 9457 problem document when there is one."""

    def __init__(self, status, problem=None, headers=None, message=None):
        self.status = status
        self.problem = problem if isinstance(problem, dict) else None
        self.headers = headers or {}
        if message is None:
            if self.problem:
                message = "%s %s: %s" % (status, self.problem.get("title", ""), self.problem.get("detail", ""))
                for e in self.problem.get("errors", []) or []:
                    where = ", ".join("%s %s" % (k, e[k]) for k in ("field", "line", "column") if k in e)
                    message += "\n  - %s%s" % ((where + ": ") if where else "", e.get("message", ""))
            else:
                message = "HTTP %s" % status
        super().__init__(message)

    @property
    def retry_after(self):
        value = self.headers.get("retry-after")
        try:
            return float(value) if value is not None else None
        except ValueError:
            return None


class Client:
    """One loopid server. Every method returns parsed JSON (or text for the
    report) and raises LoopidError on an error answer."""

    def __init__(self, url=None, api_key=None, timeout=90.0, retries=3):
        self.url = (url or os.environ.get("LOOPID_URL") or "http://127.0.0.1:8080").rstrip("/")
        self.api_key = api_key if api_key is not None else os.environ.get("LOOPID_API_KEY")
        self.timeout = timeout
        self.retries = retries  # for 429/503 with Retry-After

    # ---- transport ---------------------------------------------------------

    def request(self, method, path, body=None, content_type=None, headers=None, timeout=None):
        """Returns (status, headers with lower-case names, body bytes)."""
        data = body.encode("utf-8") if isinstance(body, str) else body
        attempt = 0
        while True:
            req = urllib.request.Request(self.url + path, data=data, method=method)
            if content_type:
                req.add_header("Content-Type", content_type)
            if self.api_key:
                req.add_header("Authorization", "Bearer " + self.api_key)
            for k, v in (headers or {}).items():
                req.add_header(k, v)
            try:
                with urllib.request.urlopen(req, timeout=timeout or self.timeout) as resp:
                    return resp.status, {k.lower(): v for k, v in resp.headers.items()}, resp.read()
            except urllib.error.HTTPError as e:
                raw = e.read()
                hdrs = {k.lower(): v for k, v in e.headers.items()}
                e.close()
                problem = None
                try:
                    problem = json.loads(raw) if raw else None
                except ValueError:
                    pass
                err = LoopidError(e.code, problem, hdrs)
                if e.code in (429, 503) and attempt < self.retries and err.retry_after is not None:
                    attempt += 1
                    time.sleep(min(err.retry_after, 30.0))
                    continue
                raise err from None
            except urllib.error.URLError as e:
                raise LoopidError(0, message="cannot reach %s: %s" % (self.url, e.reason)) from None

    def _json(self, method, path, body=None, content_type=None, headers=None, timeout=None):
        _, _, raw = self.request(method, path, body, content_type, headers, timeout)
        return json.loads(raw) if raw else None

    # ---- jobs --------------------------------------------------------------

    def submit(self, spec, idempotency_key=None):
        """Submits a JSON job spec (a dict). Returns the job status."""
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else None
        return self._json("POST", "/v1/jobs", json.dumps(spec), "application/json", headers)

    def submit_csv(self, csv_text, idempotency_key=None, **params):
        """Submits raw CSV; keyword arguments are the spec's scalar fields
        (method="ocid", order="auto", dt=0.01, ...)."""
        query = urllib.parse.urlencode({k: _scalar(v) for k, v in params.items() if v is not None})
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else None
        return self._json("POST", "/v1/jobs" + ("?" + query if query else ""), csv_text, "text/csv", headers)

    def submit_csv_file(self, path, idempotency_key=None, **params):
        with open(path, "rb") as f:
            return self.submit_csv(f.read(), idempotency_key=idempotency_key, **params)

    def submit_multipart(self, data, spec=None, validation=None, prior=None, idempotency_key=None, **params):
        """multipart/form-data with parts data (CSV), spec (dict), validation
        (CSV) and prior (dict); text or bytes for the CSV parts."""
        parts = [("data", "data.csv", "text/csv", data)]
        if spec is not None:
            parts.append(("spec", "spec.json", "application/json", json.dumps(spec)))
        if validation is not None:
            parts.append(("validation", "validation.csv", "text/csv", validation))
        if prior is not None:
            parts.append(("prior", "prior.json", "application/json", json.dumps(prior)))
        body, content_type = encode_multipart(parts)
        query = urllib.parse.urlencode({k: _scalar(v) for k, v in params.items() if v is not None})
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else None
        return self._json("POST", "/v1/jobs" + ("?" + query if query else ""), body, content_type, headers)

    def status(self, job_id, wait=None):
        return self._status(job_id, wait)[0]

    def _status(self, job_id, wait=None):
        path = "/v1/jobs/" + urllib.parse.quote(job_id)
        if wait:
            path += "?wait=%g" % min(60.0, wait)
        _, headers, raw = self.request("GET", path, timeout=self.timeout + (wait or 0))
        return json.loads(raw), headers

    def wait(self, job_id, timeout=600.0, on_progress=None):
        """Long-polls until the job ends or `timeout` seconds pass; returns
        the last status (check its "status")."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            job, headers = self._status(job_id, wait=max(1.0, min(60.0, left)))
            if on_progress:
                on_progress(job)
            if job["status"] in TERMINAL_STATES or time.monotonic() >= deadline:
                return job
            # A busy server answers a long poll at once with Retry-After.
            try:
                pause = float(headers.get("retry-after", 0))
            except ValueError:
                pause = 1.0
            if pause > 0:
                time.sleep(min(pause, max(0.0, deadline - time.monotonic())))

    def result(self, job_id):
        return self._json("GET", "/v1/jobs/%s/result" % urllib.parse.quote(job_id))

    def report(self, job_id):
        _, _, raw = self.request("GET", "/v1/jobs/%s/report" % urllib.parse.quote(job_id))
        return raw.decode("utf-8")

    def cancel(self, job_id):
        return self._json("DELETE", "/v1/jobs/" + urllib.parse.quote(job_id))

    def list(self, status=None, page_size=None, page_token=None):
        query = urllib.parse.urlencode(
            {k: v for k, v in (("status", status), ("page_size", page_size), ("page_token", page_token)) if v})
        return self._json("GET", "/v1/jobs" + ("?" + query if query else ""))

    def iter_jobs(self, status=None, page_size=100):
        token = None
        while True:
            page = self.list(status=status, page_size=page_size, page_token=token)
            for job in page["jobs"]:
                yield job
            token = page.get("next_page_token")
            if not token:
                return

    # ---- datasets and service ----------------------------------------------

    def upload_dataset(self, data, content_type="text/csv"):
        if isinstance(data, dict):
            data, content_type = json.dumps(data), "application/json"
        return self._json("POST", "/v1/datasets", data, content_type)

    def dataset(self, dataset_id):
        return self._json("GET", "/v1/datasets/" + urllib.parse.quote(dataset_id))

    def ready(self):
        try:
            return self.request("GET", "/readyz", timeout=5)[0] == 200
        except LoopidError:
            return False

    def metrics(self):
        return self.request("GET", "/metrics")[2].decode("utf-8")

    def job_url(self, job_id):
        return "%s/v1/jobs/%s" % (self.url, job_id)


def _scalar(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def encode_multipart(parts):
    """parts: (name, filename, content type, text or bytes). Returns (body, content type)."""
    boundary = "loopid-" + uuid.uuid4().hex
    chunks = []
    for name, filename, ctype, content in parts:
        if isinstance(content, str):
            content = content.encode("utf-8")
        chunks.append(("--%s\r\nContent-Disposition: form-data; name=\"%s\"; filename=\"%s\"\r\n"
                       "Content-Type: %s\r\n\r\n" % (boundary, name, filename, ctype)).encode())
        chunks.append(content)
        chunks.append(b"\r\n")
    chunks.append(("--%s--\r\n" % boundary).encode())
    return b"".join(chunks), "multipart/form-data; boundary=" + boundary


def summary(job, result=None, report_url=None):
    """A few human lines about a finished job: the model, the fits (the
    prior's too), the diagnosis findings and the report's URL."""
    lines = ["job %s: %s (attempt %s)" % (job["id"], job["status"], job.get("attempt"))]
    if job.get("error"):
        err = job["error"]
        lines.append("error: %s: %s" % (err.get("title"), err.get("detail")))
    result = result or job.get("result")
    if result:
        model = result.get("model") or {}
        lines.append("method: %s" % result.get("method"))
        lines.append("order: %s" % model.get("order"))
        hsv = result.get("hankel_singular_values") or []
        lines.append("Hankel singular values: %s" % ", ".join("%.4g" % v for v in hsv[:10] if v is not None))
        val = result.get("validation") or {}
        if val:
            lines.append("fit [%%]: %s (%s simulation)" % (_numbers(val.get("fit_percent")), val.get("simulation")))
            if val.get("prediction_fit_percent") is not None:
                lines.append("prediction fit [%%]: %s" % _numbers(val.get("prediction_fit_percent")))
            if val.get("input_fit_percent") is not None:
                lines.append("input fit [%%]: %s" % _numbers(val.get("input_fit_percent")))
            prior = val.get("prior") or {}
            if prior:
                lines.append("prior fit [%%]: %s (%s simulation)" % (_numbers(prior.get("fit_percent")), prior.get("simulation")))
        for mode in summary_modes(result.get("modes"))[:8]:
            lines.append("mode: %.4g Hz, damping %.4g%s%s" % (mode.get("frequency_hz") or 0.0, mode.get("damping_ratio") or 0.0,
                                                            " (complex pair)" if mode["pair"] else "",
                                                            "" if mode.get("stable", True) else ", unstable"))
        for w in result.get("warnings") or []:
            lines.append("warning: %s: %s" % (w.get("code"), w.get("detail")))
        diagnosis = result.get("diagnosis") or {}
        if diagnosis:
            lines.append("diagnosis (baseline %s, fit before %s %%):" % (diagnosis.get("baseline"),
                                                                      _numbers(diagnosis.get("fit_percent_before"))))
            for f in diagnosis.get("findings") or []:
                params = ", ".join("%s=%s" % (k, _numbers(v, "%.4g")) for k, v in sorted((f.get("parameters") or {}).items()))
                lines.append("  %-20s %-11s gain %s points%s" % (f.get("cause"), f.get("status"),
                                                                 _numbers(f.get("gain_percent")),
                                                                 "  " + params if params else ""))
    if report_url:
        lines.append("report: %s" % report_url)
    return "\n".join(lines)


def progress_bar(job):
    """Draws the job's progress and stage on standard error (a terminal only)."""
    if not sys.stderr.isatty():
        return
    done = job.get("status") in TERMINAL_STATES
    fraction = 1.0 if done else float(job.get("progress") or 0.0)
    width = 30
    filled = int(round(fraction * width))
    sys.stderr.write("\r[%s%s] %3d %% %-12s" % ("#" * filled, "." * (width - filled), round(100 * fraction),
                                               job.get("stage") or job.get("status")))
    if done:
        sys.stderr.write("\r%s\r" % (" " * (width + 20)))
    sys.stderr.flush()


def summary_modes(modes):
    """The result's `modes` (one entry per eigenvalue) as a person reads them:
    a complex-conjugate pair is one mode. Each returned entry is the JSON mode
    (the one with positive imaginary part for a pair) plus "pair": True/False."""
    modes = [m for m in (modes or []) if isinstance(m, dict)]

    def eig(m):
        ev = m.get("eigenvalue") or [None, None]
        return (ev[0], ev[1]) if isinstance(ev, list) and len(ev) == 2 else (None, None)

    def conjugates(a, b):
        (ra, ia), (rb, ib) = a, b
        if None in (ra, ia, rb, ib) or ia == 0:
            return False
        scale = max(1.0, abs(ra), abs(ia))
        return abs(ra - rb) <= 1e-9 * scale and abs(ia + ib) <= 1e-9 * scale

    out = []
    for i, m in enumerate(modes):
        paired = any(j != i and conjugates(eig(m), eig(o)) for j, o in enumerate(modes))
        if paired and eig(m)[1] < 0:
            continue  # listed with its partner
        out.append(dict(m, pair=paired))
    return out


def _numbers(values, fmt="%.2f"):
    if values is None:
        return "n/a"
    if not isinstance(values, (list, tuple)):
        values = [values]
    return ", ".join(fmt % v if isinstance(v, (int, float)) else str(v) for v in values)


def _write_or_print(text, out):
    if out:
        with open(out, "w", encoding="utf-8") as f:
            f.write(text)
    else:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="loopid_client.py", description="loopid HTTP API client")
    parser.add_argument("--url", default=None, help="server URL (LOOPID_URL, default http://127.0.0.1:8080)")
    parser.add_argument("--api-key", default=None, help="API key (LOOPID_API_KEY)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("submit", help="submit a CSV dataset as a job")
    p.add_argument("data", help="CSV file")
    p.add_argument("--method")
    p.add_argument("--order")
    p.add_argument("--markov-order", help="ARX order p (with --method frequency: the older spelling of --degree)")
    p.add_argument("--degree", help="method frequency: matrix-fraction degree p or auto")
    p.add_argument("--dt")
    p.add_argument("--timeout-s")
    p.add_argument("--spec", help="JSON file with more spec fields (sent as multipart)")
    p.add_argument("--validation", help="validation CSV (sent as multipart)")
    p.add_argument("--prior", help="prior model JSON (sent as multipart)")
    p.add_argument("--idempotency-key")
    p.add_argument("--wait", action="store_true", help="wait for the job and print a summary")
    p.add_argument("--timeout", type=float, default=600.0, help="how long --wait waits [s]")

    for name, text in (("wait", "wait for a job to end"), ("status", "print a job's status"),
                       ("cancel", "cancel a job")):
        p = sub.add_parser(name, help=text)
        p.add_argument("job_id")
        if name == "wait":
            p.add_argument("--timeout", type=float, default=600.0)
    p = sub.add_parser("result", help="print or save a job's result JSON")
    p.add_argument("job_id")
    p.add_argument("--out")
    p = sub.add_parser("report", help="print or save a job's HTML report")
    p.add_argument("job_id")
    p.add_argument("--out")
    p = sub.add_parser("list", help="list jobs, newest first")
    p.add_argument("--status")
    p.add_argument("--page-size", type=int)
    p = sub.add_parser("dataset", help="upload a dataset (CSV or JSON) for reuse")
    p.add_argument("file")

    args = parser.parse_args(argv)
    client = Client(args.url, args.api_key)
    try:
        if args.command == "submit":
            params = {"method": args.method, "order": args.order, "markov_order": args.markov_order,
                      "degree": args.degree, "dt": args.dt, "timeout_s": args.timeout_s}
            params = {k: v for k, v in params.items() if v is not None}
            with open(args.data, "rb") as f:
                data = f.read()
            if args.spec or args.validation or args.prior:
                spec = None
                if args.spec:
                    with open(args.spec, encoding="utf-8") as f:
                        spec = json.load(f)
                validation = open(args.validation, "rb").read() if args.validation else None
                prior = None
                if args.prior:
                    with open(args.prior, encoding="utf-8") as f:
                        prior = json.load(f)
                job = client.submit_multipart(data, spec, validation, prior, args.idempotency_key, **params)
            else:
                job = client.submit_csv(data, args.idempotency_key, **params)
            print("job %s %s" % (job["id"], job["status"]))
            print("url %s" % client.job_url(job["id"]))
            if not args.wait:
                return 0
            job = client.wait(job["id"], args.timeout, on_progress=progress_bar)
            print(summary(job, report_url=client.job_url(job["id"]) + "/report"))
            return _exit_for(job)
        if args.command == "wait":
            job = client.wait(args.job_id, args.timeout, on_progress=progress_bar)
            print(summary(job, report_url=client.job_url(job["id"]) + "/report"))
            return _exit_for(job)
        if args.command == "status":
            print(json.dumps(client.status(args.job_id), indent=2))
            return 0
        if args.command == "cancel":
            job = client.cancel(args.job_id)
            print("job %s %s" % (job["id"], job["status"]))
            return 0
        if args.command == "result":
            _write_or_print(json.dumps(client.result(args.job_id), indent=2), args.out)
            return 0
        if args.command == "report":
            _write_or_print(client.report(args.job_id), args.out)
            return 0
        if args.command == "list":
            page = client.list(status=args.status, page_size=args.page_size)
            for job in page["jobs"]:
                print("%s  %-9s  %s  attempt %s" % (job["id"], job["status"], job["created_at"], job["attempt"]))
            if page.get("next_page_token"):
                print("next_page_token %s" % page["next_page_token"])
            return 0
        if args.command == "dataset":
            with open(args.file, "rb") as f:
                data = f.read()
            ctype = "application/json" if args.file.endswith(".json") else "text/csv"
            print(json.dumps(client.upload_dataset(data, ctype), indent=2))
            return 0
    except LoopidError as e:
        print("error: %s" % e, file=sys.stderr)
        if e.status == 0 or e.status >= 500 or e.status == 429:
            return 3
        return 2
    except OSError as e:
        print("error: %s" % e, file=sys.stderr)
        return 2
    return 2


def _exit_for(job):
    if job["status"] == "succeeded":
        return 0
    if job["status"] in ("failed", "cancelled"):
        return 1
    return 4


if __name__ == "__main__":
    sys.exit(main())
