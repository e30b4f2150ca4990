"""A corpus of malformed requests: each must get a 4xx problem document with
a message that says what is wrong (and where, for data errors), nothing may
be stored for it, and the server must stay healthy."""

import json
import socket

from service_common import ServiceTest, gen_data, main, small_csv
import loopid_client

GOOD = small_csv(300, seed=7)
ROWS = GOOD.splitlines()


def csv_with(lines):
    return "\n".join(lines) + "\n"


def bad_time_csv():
    lines = ROWS[:]
    parts = lines[40].split(",")
    parts[0] = "0.4123"
    lines[40] = ",".join(parts)
    return csv_with(lines)


def cell(row, col, value):
    lines = ROWS[:]
    parts = lines[row].split(",")
    parts[col] = value
    lines[row] = ",".join(parts)
    return csv_with(lines)


def constant_input_csv():
    out = [ROWS[0]]
    for line in ROWS[1:]:
        t, r, u, y = line.split(",")
        out.append("%s,1.0,1.0,%s" % (t, y))
    return csv_with(out)


def wide_csv(inputs=35, outputs=35, rows=60):
    import random
    rng = random.Random(3)
    header = ["t"] + ["u%d" % i for i in range(1, inputs + 1)] + ["y%d" % i for i in range(1, outputs + 1)]
    lines = [",".join(header)]
    for k in range(rows):
        lines.append(",".join(["%.2f" % (k * 0.01)] + ["%.4f" % rng.gauss(0, 1) for _ in range(inputs + outputs)]))
    return csv_with(lines)


def multipart(parts):
    body, ctype = loopid_client.encode_multipart(parts)
    return body, {"Content-Type": ctype}


CSV = {"Content-Type": "text/csv"}
JSON = {"Content-Type": "application/json"}
SIGNALS = gen_data.closed_loop_signals(300, seed=7)

# (name, method, path, body, headers, allowed statuses, words of which one must appear, needs a location)
CORPUS = [
    ("json syntax error", "POST", "/v1/jobs", '{"dataset": {"csv": "t,u1', JSON, (400,), ("json", "parse", "syntax"), False),
    ("json not an object", "POST", "/v1/jobs", "[1, 2, 3]", JSON, (400,), ("object",), False),
    ("unknown spec field", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "bogus_field": 1}), JSON, (400,),
     ("bogus_field",), False),
    ("missing dataset", "POST", "/v1/jobs", json.dumps({"method": "ocid"}), JSON, (400, 422), ("dataset",), False),
    ("unknown method", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "method": "magic"}), JSON, (400, 422),
     ("method",), False),
    ("negative order", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "order": -3}), JSON, (400, 422),
     ("order",), False),
    ("order not a number", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "order": "lots"}), JSON, (400, 422),
     ("order",), False),
    ("holdout out of range", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "validation": {"holdout": 1.5}}),
     JSON, (400, 422), ("holdout",), False),
    ("negative timeout", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "timeout_s": -1}), JSON, (400, 422),
     ("timeout",), False),
    ("malformed prior model", "POST", "/v1/jobs", json.dumps({"dataset": SIGNALS, "prior_model": {"A": "x"}}), JSON,
     (400, 422), ("prior", "model", "a"), False),
    ("json signals of unequal length", "POST", "/v1/jobs",
     json.dumps({"dataset": {"dt": 0.01, "signals": {"u1": [1, 2, 3, 4], "y1": [1, 2]}}}), JSON, (400, 422),
     ("length", "samples", "signals"), False),
    ("malformed dataset id", "POST", "/v1/jobs", json.dumps({"dataset": {"id": "not-an-id"}}), JSON, (400, 404, 422),
     ("not-an-id", "dataset"), False),
    ("ragged csv row", "POST", "/v1/jobs", csv_with(ROWS[:50] + ["0.5,1.0,2.0"] + ROWS[51:]), CSV, (400,),
     ("column", "field", "cells", "row"), True),
    ("non-numeric cell", "POST", "/v1/jobs", cell(20, 3, "abc"), CSV, (400,), ("abc", "numeric", "number"), True),
    ("NaN cell", "POST", "/v1/jobs", cell(30, 2, "NaN"), CSV, (400,), ("nan", "finite"), True),
    ("Inf cell", "POST", "/v1/jobs", cell(31, 2, "inf"), CSV, (400,), ("inf", "finite"), True),
    ("non-uniform time", "POST", "/v1/jobs", bad_time_csv(), CSV, (400,), ("uniform", "time", "step"), True),
    ("too few samples", "POST", "/v1/jobs", csv_with(ROWS[:4]), CSV, (400, 422), ("samples", "few"), False),
    ("duplicated column names", "POST", "/v1/jobs", csv_with(["t,r1,u1,u1"] + ROWS[1:]), CSV, (400,),
     ("duplicate", "u1"), False),
    ("unknown column role", "POST", "/v1/jobs", csv_with(["t,r1,u1,zz1"] + ROWS[1:]), CSV, (400,), ("zz1",), False),
    ("input without excitation", "POST", "/v1/jobs", constant_input_csv(), CSV, (400, 422),
     ("excitation", "constant"), False),
    ("empty csv body", "POST", "/v1/jobs", "", CSV, (400,), ("empty", "header", "no data"), False),
    ("csv header only", "POST", "/v1/jobs", "t,r1,u1,y1\n", CSV, (400, 422), ("samples", "no data", "rows", "empty"),
     False),
    ("unknown query parameter", "POST", "/v1/jobs?colour=blue", GOOD, CSV, (400,), ("colour",), False),
    ("bad query value", "POST", "/v1/jobs?order=abc", GOOD, CSV, (400, 422), ("order",), False),
    ("repeated query parameter", "POST", "/v1/jobs?method=ocid&method=okid", GOOD, CSV, (400,), ("method",), False),
    ("text/plain body", "POST", "/v1/jobs", GOOD, {"Content-Type": "text/plain"}, (415,), ("text/csv",), False),
    ("form-encoded body (curl default)", "POST", "/v1/jobs", GOOD,
     {"Content-Type": "application/x-www-form-urlencoded"}, (415,), ("text/csv",), False),
    ("query parameters with a JSON body", "POST", "/v1/jobs?method=ocid", json.dumps({"dataset": SIGNALS}), JSON,
     (400,), ("query",), False),
    ("multipart unknown part", "POST", "/v1/jobs",) + multipart([("data", "d.csv", "text/csv", GOOD),
                                                                ("extra", "x", "text/plain", "x")]) +
    ((400,), ("extra",), False),
    ("multipart without data", "POST", "/v1/jobs",) + multipart([("validation", "v.csv", "text/csv", GOOD)]) +
    ((400,), ("data",), False),
    ("multipart spec not JSON", "POST", "/v1/jobs",) + multipart([("data", "d.csv", "text/csv", GOOD),
                                                                 ("spec", "s.json", "application/json", "{nope")]) +
    ((400,), ("spec", "json"), False),
    ("multipart field given twice", "POST", "/v1/jobs?method=ocid",) + multipart(
        [("data", "d.csv", "text/csv", GOOD), ("spec", "s.json", "application/json", '{"method": "okid"}')]) +
    ((400,), ("method",), False),
    ("idempotency key too long", "POST", "/v1/jobs", GOOD, dict(CSV, **{"Idempotency-Key": "k" * 300}), (400,),
     ("idempotency",), False),
    ("wait not a number", "GET", "/v1/jobs/job_00000000000000000000000000000000?wait=soon", None, {}, (400, 404),
     ("wait", "no job"), False),
    ("list: unknown status", "GET", "/v1/jobs?status=sleeping", None, {}, (400,), ("status",), False),
    ("list: page_size 0", "GET", "/v1/jobs?page_size=0", None, {}, (400,), ("page_size",), False),
    ("list: forged page token", "GET", "/v1/jobs?page_token=%21%21%21", None, {}, (400,), ("page_token",), False),
    ("list: unknown parameter", "GET", "/v1/jobs?sort=asc", None, {}, (400,), ("sort",), False),
    ("dataset: text/plain", "POST", "/v1/datasets", GOOD, {"Content-Type": "text/plain"}, (415,), ("csv",), False),
    ("dataset: malformed csv", "POST", "/v1/datasets", cell(10, 1, "x1"), CSV, (400,), ("x1", "numeric", "number"),
     True),
    ("dataset: query parameter", "POST", "/v1/datasets?dt=0.1", GOOD, CSV, (400,), ("dt",), False),
    ("regression wider than the server allows", "POST", "/v1/jobs?markov_order=5000", GOOD, CSV, (422,),
     ("regressors", "--max-regressors"), False),
    ("timeout above the server limit", "POST", "/v1/jobs?timeout_s=99999", GOOD, CSV, (422,), ("--max-job-timeout",),
     False),
    ("more signals than the server allows", "POST", "/v1/jobs", wide_csv(), CSV, (422,), ("signals", "--max-channels"),
     False),
    ("unsupported method on jobs", "PUT", "/v1/jobs", GOOD, CSV, (404, 405), ("put", "route"), False),
]


class BadInput(ServiceTest):
    SERVER_ARGS = ("--workers", "1")

    def test_corpus(self):
        self.assertGreaterEqual(len(CORPUS), 25)
        failures = []
        for name, method, path, body, headers, allowed, words, needs_location in CORPUS:
            code, hdrs, doc = self.server.json(method, path, body, headers)
            try:
                self.assertIn(code, allowed, "%s: %s %s" % (name, code, doc))
                self.assertTrue(hdrs.get("content-type", "").startswith("application/problem+json"), name)
                self.assertTrue(hdrs.get("x-request-id"), name)
                for key in ("type", "title", "status", "detail"):
                    self.assertIn(key, doc, name)
                self.assertEqual(doc["status"], code, name)
                text = json.dumps(doc).lower()
                self.assertTrue(any(w.lower() in text for w in words), "%s: none of %s in %s" % (name, words, doc))
                if needs_location:
                    self.assertTrue(doc.get("errors"), "%s: no errors[] in %s" % (name, doc))
                    located = [e for e in doc["errors"] if "line" in e or "column" in e]
                    self.assertTrue(located, "%s: no line/column in %s" % (name, doc))
            except AssertionError as e:
                failures.append(str(e))
        self.assertFalse(failures, "\n".join(failures))
        # Nothing was stored for any of them.
        code, _, page = self.server.json("GET", "/v1/jobs")
        self.assertEqual((code, page["jobs"]), (200, []))

    def test_raw_protocol_garbage(self):
        # Not checked against api/openapi.yaml: requests that do not parse
        # as HTTP (or whose target is too long to route) name no operation.
        for payload in (b"NOT HTTP AT ALL\r\n\r\n", b"GET\r\n\r\n",
                        b"GET /" + b"a" * 9000 + b" HTTP/1.1\r\nHost: x\r\n\r\n"):
            with socket.create_connection(("127.0.0.1", self.server.port), timeout=10) as s:
                s.sendall(payload)
                data = b""
                while b"\r\n\r\n" not in data:
                    chunk = s.recv(4096)
                    if not chunk:
                        break
                    data += chunk
            status = int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/1.1 ") else 0
            self.assertTrue(400 <= status < 500, data[:200])
            self.assertIn(b"X-Request-Id", data)
        # a request with a 2 KiB header value is fine; the server is healthy
        code, _, _ = self.server.request("GET", "/livez", headers={"X-Pad": "p" * 2048})
        self.assertEqual(code, 200)

    def test_zz_healthy_after(self):
        self.assertEqual(self.server.request("GET", "/livez")[0], 200)
        self.assertEqual(self.server.request("GET", "/readyz")[0], 200)
        code, _, doc = self.server.submit_csv(GOOD, "method=ocid")
        self.assertEqual(code, 202, doc)
        done = self.server.wait_job(doc["id"], 30)
        self.assertEqual(done["status"], "succeeded", done)
        # every bad request above was answered, none with a 5xx
        _, _, raw = self.server.request("GET", "/metrics")
        for line in raw.decode().splitlines():
            if line.startswith("loopid_http_requests_total{"):
                self.assertNotRegex(line, r'code="5\d\d"', line)


if __name__ == "__main__":
    main()
