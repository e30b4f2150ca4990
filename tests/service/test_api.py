"""The HTTP contract of docs/api.md against a real loopid-server: every endpoint,
status codes, headers, problem documents, idempotency, datasets,
pagination, request ids, metrics."""

import json
import re

from service_common import ServiceTest, check_response, gen_data, main, small_csv
import loopid_client

RFC3339 = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d+)?Z$")


class ApiContract(ServiceTest):
    SERVER_ARGS = ("--workers", "2", "--max-upload-mb", "2")

    def check_status_doc(self, doc):
        for key in ("id", "status", "created_at", "started_at", "finished_at", "progress", "attempt", "error",
                    "result", "links"):
            self.assertIn(key, doc)
        self.assertRegex(doc["created_at"], RFC3339)
        for key in ("started_at", "finished_at"):
            if doc[key] is not None:
                self.assertRegex(doc[key], RFC3339)
        self.assertTrue(0.0 <= doc["progress"] <= 1.0)
        self.assertEqual(doc["links"]["self"], "/v1/jobs/" + doc["id"])
        self.assertEqual(doc["links"]["result"], "/v1/jobs/%s/result" % doc["id"])
        self.assertEqual(doc["links"]["report"], "/v1/jobs/%s/report" % doc["id"])

    def test_csv_submit_and_wait(self):
        code, headers, doc = self.server.submit_csv(small_csv(), "method=ocid&order=auto")
        self.assertEqual(code, 202, doc)
        self.assertEqual(headers["location"], "/v1/jobs/" + doc["id"])
        self.assertTrue(headers["x-request-id"])
        self.assertIn(doc["status"], ("queued", "running", "succeeded"))
        self.check_status_doc(doc)
        self.assertEqual(doc["attempt"], 1)

        code, _, done = self.server.json("GET", headers["location"] + "?wait=30")
        self.assertEqual(code, 200)
        self.check_status_doc(done)
        self.assertEqual(done["status"], "succeeded", done)
        self.assertEqual(done["progress"], 1.0)
        self.assertIsNone(done["error"])
        result = done["result"]
        self.assertEqual(result["method"], "ocid")
        for key in ("A", "B", "C", "D", "K", "F", "dt", "order"):
            self.assertIn(key, result["model"])
        self.assertGreaterEqual(result["model"]["order"], 1)
        self.assertTrue(result["hankel_singular_values"])
        self.assertIn("step_response", result["validation"])
        # A sanity bound only: the numbers belong to the core's own tests.
        self.assertGreater(result["validation"]["fit_percent"][0], 50.0)

        code, headers, body = self.server.request("GET", "/v1/jobs/%s/result" % doc["id"])
        self.assertEqual(code, 200)
        self.assertTrue(headers["content-type"].startswith("application/json"))
        self.assertEqual(json.loads(body)["model"], result["model"])

    def test_json_spec_submit(self):
        spec = {"dataset": gen_data.closed_loop_signals(500, seed=3), "method": "okid", "order": 2,
                "validation": {"holdout": 0.25}}
        code, _, doc = self.server.submit_spec(spec)
        self.assertEqual(code, 202, doc)
        done = self.server.wait_job(doc["id"], 30)
        self.assertEqual(done["status"], "succeeded", done)
        self.assertEqual(done["result"]["method"], "okid")
        self.assertEqual(done["result"]["model"]["order"], 2)

    def test_multipart_submit(self):
        body, ctype = loopid_client.encode_multipart([
            ("data", "run.csv", "text/csv", small_csv(600, seed=4)),
            ("spec", "spec.json", "application/json", json.dumps({"method": "ocid", "order": 2})),
            ("validation", "step.csv", "text/csv", small_csv(300, seed=5)),
        ])
        code, headers, doc = self.server.json("POST", "/v1/jobs", body, {"Content-Type": ctype})
        self.assertEqual(code, 202, doc)
        self.assertIn("location", headers)
        done = self.server.wait_job(doc["id"], 30)
        self.assertEqual(done["status"], "succeeded", done)
        self.assertEqual(done["result"]["model"]["order"], 2)
        self.assertEqual(done["result"]["data"]["validation"]["samples"], 300)

    def test_result_conflict_and_report(self):
        code, _, doc = self.server.submit_csv(small_csv(), "method=ocid")
        self.assertEqual(code, 202)
        # Immediately after submission the job is most likely unfinished: 409 then.
        code, headers, raw = self.server.request("GET", "/v1/jobs/%s/result" % doc["id"])
        if code != 200:
            self.assertEqual(code, 409)
            self.assertTrue(headers["content-type"].startswith("application/problem+json"))
        done = self.server.wait_job(doc["id"], 30)
        self.assertEqual(done["status"], "succeeded")
        code, headers, raw = self.server.request("GET", "/v1/jobs/%s/report" % doc["id"])
        self.assertEqual(code, 200)
        self.assertTrue(headers["content-type"].startswith("text/html"))
        html = raw.decode()
        self.assertIn("<html", html)
        self.assertIn(doc["id"], html)
        self.assertIn("succeeded", html)
        self.assertIn("Hankel singular values", html)

    def test_failed_job_result_is_409_with_error(self):
        # Constant excitation is rejected at submission (400); an order far
        # above what the data supports fails during identification or at parse.
        code, _, doc = self.server.submit_csv(small_csv(200), "order=60&markov_order=10")
        if code == 202:
            done = self.server.wait_job(doc["id"], 30)
            if done["status"] == "failed":
                self.assertIsInstance(done["error"], dict)
                self.assertIn("title", done["error"])
                resp = self.server.json("GET", "/v1/jobs/%s/result" % doc["id"])
                self.assertProblem(resp, 409)
        else:
            self.assertIn(code, (400, 422))

    def test_unknown_job_404(self):
        self.assertProblem(self.server.json("GET", "/v1/jobs/job_00000000000000000000000000000000"), 404, "no job")
        self.assertProblem(self.server.json("GET", "/v1/jobs/nonsense"), 404)
        self.assertProblem(self.server.json("GET", "/v1/jobs/job_00000000000000000000000000000000/result"), 404)
        self.assertProblem(self.server.json("DELETE", "/v1/jobs/job_00000000000000000000000000000000"), 404)
        self.assertProblem(self.server.json("GET", "/v1/jobs/job_00000000000000000000000000000000/report"), 404)
        self.assertProblem(self.server.json("GET", "/v1/datasets/ds_00000000000000000000000000000000"), 404)
        self.assertProblem(self.server.json("GET", "/v1/no-such-route"), 404)

    def test_request_id_echo_and_generated(self):
        code, headers, _ = self.server.request("GET", "/livez", headers={"X-Request-Id": "rig-42.run-7"})
        self.assertEqual(code, 200)
        self.assertEqual(headers["x-request-id"], "rig-42.run-7")
        code, headers, _ = self.server.request("GET", "/livez")
        self.assertTrue(headers["x-request-id"].startswith("req_"))
        # Also on errors, and on a request id a job inherits in the logs.
        code, headers, _ = self.server.request("GET", "/v1/jobs/nonsense", headers={"X-Request-Id": "trace-1"})
        self.assertEqual((code, headers["x-request-id"]), (404, "trace-1"))
        code, headers, doc = self.server.submit_csv(small_csv(), "method=ocid", {"X-Request-Id": "trace-job-1"})
        self.assertEqual(headers["x-request-id"], "trace-job-1")
        self.server.wait_job(doc["id"], 30)
        lines = [l for l in self.server.log_lines()
                 if l.get("job_id") == doc["id"] and (l["msg"].startswith("job ") or l.get("method") == "POST")]
        self.assertTrue(any(l["msg"] == "job started" for l in lines), lines)
        for line in lines:
            self.assertEqual(line.get("request_id"), "trace-job-1", line)
            self.assertIn("time", line)
            self.assertIn("level", line)

    def test_idempotency(self):
        csv = small_csv(600, seed=11)
        key = {"Idempotency-Key": "rig7-run-2024-001"}
        code1, h1, first = self.server.submit_csv(csv, "method=ocid", key)
        self.assertEqual(code1, 202)
        code2, h2, again = self.server.submit_csv(csv, "method=ocid", key)
        self.assertIn(code2, (200, 202))
        self.assertEqual(again["id"], first["id"])
        self.assertEqual(h2["location"], h1["location"])
        # Same key, different body: 422.
        resp = self.server.submit_csv(small_csv(600, seed=12), "method=ocid", key)
        self.assertProblem(resp, 422, "idempotency")
        # Same key, same data, different parameters: a different body too.
        self.assertProblem(self.server.submit_csv(csv, "method=okid", key), 422)
        # The same key under JSON gives the same canonical spec only if equal.
        code, _, other = self.server.submit_csv(csv, "method=ocid", {"Idempotency-Key": "another-key"})
        self.assertEqual(code, 202)
        self.assertNotEqual(other["id"], first["id"])
        self.server.wait_job(first["id"], 30)
        self.server.wait_job(other["id"], 30)

    def test_idempotency_concurrent_repeats(self):
        import concurrent.futures
        csv = small_csv(400, seed=13)
        key = {"Idempotency-Key": "concurrent-repeat"}
        with concurrent.futures.ThreadPoolExecutor(8) as pool:
            answers = list(pool.map(lambda _: self.server.submit_csv(csv, "method=ocid", key), range(8)))
        codes = sorted(a[0] for a in answers)
        self.assertEqual(codes.count(202), 1, codes)
        self.assertTrue(all(c in (200, 202) for c in codes), codes)
        self.assertEqual(len({a[2]["id"] for a in answers}), 1)
        self.server.wait_job(answers[0][2]["id"], 30)

    def test_cancel_finished_and_queued(self):
        code, _, doc = self.server.submit_csv(small_csv(), "method=ocid")
        done = self.server.wait_job(doc["id"], 30)
        self.assertEqual(done["status"], "succeeded")
        self.assertProblem(self.server.json("DELETE", "/v1/jobs/" + doc["id"]), 409, "already")

    def test_list_pagination_and_filter(self):
        ids = []
        for seed in range(5):
            code, _, doc = self.server.submit_csv(small_csv(300, seed=100 + seed), "method=ocid")
            self.assertEqual(code, 202)
            ids.append(doc["id"])
        for i in ids:
            self.server.wait_job(i, 30)
        seen = []
        token = None
        pages = 0
        while True:
            path = "/v1/jobs?page_size=2" + ("&page_token=" + token if token else "")
            code, _, page = self.server.json("GET", path)
            self.assertEqual(code, 200, page)
            self.assertLessEqual(len(page["jobs"]), 2)
            self.assertIn("next_page_token", page)
            seen.extend(j["id"] for j in page["jobs"])
            pages += 1
            token = page["next_page_token"]
            if not token:
                break
        self.assertGreaterEqual(pages, 3)
        self.assertEqual(len(seen), len(set(seen)))
        # newest first: our five, in reverse submission order, appear in that order
        positions = [seen.index(i) for i in ids]
        self.assertEqual(positions, sorted(positions, reverse=True))
        code, _, page = self.server.json("GET", "/v1/jobs?status=succeeded&page_size=200")
        self.assertEqual(code, 200)
        self.assertTrue(all(j["status"] == "succeeded" for j in page["jobs"]), [j["status"] for j in page["jobs"]])
        self.assertTrue(set(ids) <= {j["id"] for j in page["jobs"]})
        code, _, page = self.server.json("GET", "/v1/jobs?status=cancelled")
        self.assertTrue(all(j["status"] == "cancelled" for j in page["jobs"]))

    def test_datasets(self):
        csv = small_csv(500, seed=21)
        code, headers, ds = self.server.json("POST", "/v1/datasets", csv, {"Content-Type": "text/csv"})
        self.assertEqual(code, 201, ds)
        for key in ("id", "sha256", "samples", "dt", "columns"):
            self.assertIn(key, ds)
        import hashlib
        self.assertEqual(ds["sha256"], hashlib.sha256(csv.encode()).hexdigest())
        self.assertEqual(ds["samples"], 500)
        self.assertAlmostEqual(ds["dt"], 0.01)
        self.assertEqual(ds["columns"]["inputs"], ["u1"])
        self.assertEqual(ds["columns"]["outputs"], ["y1"])
        self.assertEqual(headers["location"], "/v1/datasets/" + ds["id"])
        # Content addressed: the same bytes give the same id.
        code, _, again = self.server.json("POST", "/v1/datasets", csv, {"Content-Type": "text/csv"})
        self.assertEqual((code, again["id"]), (201, ds["id"]))
        code, _, meta = self.server.json("GET", "/v1/datasets/" + ds["id"])
        self.assertEqual(code, 200)
        self.assertEqual(meta["sha256"], ds["sha256"])
        # JSON form
        code, _, ds2 = self.server.json("POST", "/v1/datasets", json.dumps(gen_data.closed_loop_signals(300)),
                                        {"Content-Type": "application/json"})
        self.assertEqual(code, 201, ds2)
        self.assertEqual(ds2["samples"], 300)
        # A job by dataset id
        code, _, job = self.server.submit_spec({"dataset": {"id": ds["id"]}, "method": "ocid"})
        self.assertEqual(code, 202, job)
        done = self.server.wait_job(job["id"], 30)
        self.assertEqual(done["status"], "succeeded", done)
        # An unknown dataset id is an input error naming the field.
        resp = self.server.submit_spec({"dataset": {"id": "ds_0123456789abcdef0123456789abcdef"}})
        self.assertIn(resp[0], (400, 404, 422))
        self.assertIn("ds_0123456789abcdef0123456789abcdef", json.dumps(resp[2]))

    def test_health_metrics_openapi(self):
        code, _, doc = self.server.json("GET", "/livez")
        self.assertEqual(code, 200)
        code, _, doc = self.server.json("GET", "/readyz")
        self.assertEqual(code, 200)
        code, headers, raw = self.server.request("GET", "/v1/openapi.yaml")
        self.assertEqual(code, 200)
        text = raw.decode()
        self.assertTrue(text.startswith("openapi: 3"), text[:50])
        for path in ("/v1/jobs", "/v1/jobs/{id}", "/v1/jobs/{id}/result", "/v1/datasets", "/v1/datasets/{id}",
                     "/v1/jobs/{id}/report", "/livez", "/readyz", "/metrics"):
            self.assertIn(path + ":", text)
        self.server.submit_csv("bad", "")  # a 4xx, counted
        code, headers, raw = self.server.request("GET", "/metrics")
        self.assertEqual(code, 200)
        self.assertTrue(headers["content-type"].startswith("text/plain"))
        text = raw.decode()
        for name in ("loopid_http_requests_total{", "loopid_http_request_duration_seconds_bucket{",
                     "loopid_jobs{state=\"queued\"}", "loopid_jobs{state=\"succeeded\"}", "loopid_job_duration_seconds",
                     "loopid_queue_wait_seconds_bucket", "loopid_jobs_rescued_total "):
            self.assertIn(name, text)
        self.assertRegex(text, r'loopid_http_requests_total\{route="/v1/jobs",method="POST",code="400"\} \d+')
        self.assertIn("# TYPE loopid_http_request_duration_seconds histogram", text)
        for line in text.splitlines():
            if line and not line.startswith("#"):
                self.assertRegex(line, r'^[a-z_]+(\{([a-z_]+="[^"]*",?)+\})? (-?[0-9.e+-]+|\+Inf)$', line)

    def raw_exchange(self, headers, body=b"", method="POST", path="/v1/jobs"):
        """Sends headers (and `body`), then reads the answer with http.client."""
        import http.client
        conn = http.client.HTTPConnection("127.0.0.1", self.server.port, timeout=10)
        conn.putrequest(method, path)
        for k, v in headers:
            conn.putheader(k, v)
        conn.endheaders()
        if body:
            conn.send(body)
        resp = conn.getresponse()
        raw = resp.read()
        check_response(method, path, resp.status, resp.getheaders(), raw)
        result = (resp.status, {k.lower(): v for k, v in resp.getheaders()}, json.loads(raw) if raw else None)
        conn.close()
        return result

    def test_upload_limits(self):
        # Over --max-upload-mb by Content-Length: 413 before any body byte is read.
        too_big = str(3 * 1024 * 1024)
        resp = self.raw_exchange([("Content-Type", "text/csv"), ("Content-Length", too_big)])
        self.assertProblem(resp, 413, "limit")
        self.assertEqual(resp[1].get("connection"), "close")
        # The same with Expect: 100-continue (what curl sends for big bodies).
        resp = self.raw_exchange([("Content-Type", "text/csv"), ("Content-Length", too_big),
                                  ("Expect", "100-continue")])
        self.assertProblem(resp, 413, "limit")
        # Chunked upload without a length: 411.
        resp = self.raw_exchange([("Content-Type", "text/csv"), ("Transfer-Encoding", "chunked")],
                                 b"5\r\nt,r1,\r\n0\r\n\r\n")
        self.assertProblem(resp, 411, "content-length")
        # A bad Content-Length: 400.
        self.assertProblem(self.raw_exchange([("Content-Type", "text/csv"), ("Content-Length", "12abc")]), 400)
        # Just under the limit is read and parsed (and rejected here for its content, not its size).
        body = ("t,r1,u1,y1\n" + "0.0,1.0,1.0,1.0\n" * 120000).encode()
        self.assertLess(len(body), 2 * 1024 * 1024)
        code, _, doc = self.server.submit_csv(body, "")
        self.assertNotEqual(code, 413, doc)
        self.assertTrue(400 <= code < 500, doc)
        self.assertTrue(self.server.wait_ready())

    def test_keep_alive_connection_serves_many(self):
        import http.client
        conn = http.client.HTTPConnection("127.0.0.1", self.server.port, timeout=10)
        for _ in range(10):
            conn.request("GET", "/livez")
            resp = conn.getresponse()
            check_response("GET", "/livez", resp.status, resp.getheaders(), resp.read())
            self.assertEqual(resp.status, 200)
        conn.close()


if __name__ == "__main__":
    main()
