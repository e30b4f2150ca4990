"""API keys: Bearer auth on every /v1 route, per-key isolation (another
key's job or dataset is 404), unauthenticated health endpoints, the
per-key in-flight limit (429 with Retry-After)."""

import os

from service_common import Server, ServiceTest, gen_data, main, small_csv

ALICE = "alice-key-0123456789"
BOB = "bob-key-9876543210"
ANON_KEY = "anonymous-key-abcdef"


class Auth(ServiceTest):
    @classmethod
    def setUpClass(cls):
        import tempfile
        cls.keydir = tempfile.mkdtemp(prefix="loopid-keys-")
        cls.keyfile = os.path.join(cls.keydir, "keys")
        with open(cls.keyfile, "w") as f:
            f.write("# test keys\nalice:%s\n\nbob:%s\n%s\n" % (ALICE, BOB, ANON_KEY))
        cls.server = Server(args=("--workers", "1", "--api-keys", cls.keyfile)).start()

    @classmethod
    def tearDownClass(cls):
        super().tearDownClass()
        import shutil
        shutil.rmtree(cls.keydir, ignore_errors=True)

    def h(self, key, extra=None):
        out = {"Authorization": "Bearer " + key}
        out.update(extra or {})
        return out

    def test_missing_and_wrong_key(self):
        for path in ("/v1/jobs", "/v1/jobs/job_00000000000000000000000000000000", "/v1/openapi.yaml",
                     "/v1/datasets/ds_00000000000000000000000000000000"):
            code, headers, doc = self.server.json("GET", path)
            self.assertProblem((code, headers, doc), 401)
            self.assertIn("bearer", headers.get("www-authenticate", "").lower())
        resp = self.server.json("GET", "/v1/jobs", headers={"Authorization": "Bearer not-a-key-at-all"})
        self.assertProblem(resp, 401, "not valid")
        resp = self.server.json("GET", "/v1/jobs", headers={"Authorization": "Basic " + ALICE})
        self.assertProblem(resp, 401)
        # A POST with a body is refused before the body matters.
        resp = self.server.submit_csv(small_csv(), "method=ocid")
        self.assertProblem(resp, 401)

    def test_health_needs_no_key(self):
        for path in ("/livez", "/readyz"):
            self.assertEqual(self.server.request("GET", path)[0], 200, path)
        # The metrics need a key when keys are on (--metrics-auth auto).
        self.assertProblem(self.server.json("GET", "/metrics"), 401)
        self.assertEqual(self.server.request("GET", "/metrics", headers=self.h(ALICE))[0], 200)

    def test_isolation(self):
        code, headers, job = self.server.submit_csv(small_csv(), "method=ocid", self.h(ALICE))
        self.assertEqual(code, 202, job)
        done = self.server.wait_job(job["id"], 30, headers=self.h(ALICE))
        self.assertIn(done["status"], ("succeeded", "failed"))
        # Bob cannot see, fetch, cancel or report Alice's job.
        for method, path in (("GET", "/v1/jobs/" + job["id"]), ("GET", "/v1/jobs/%s/result" % job["id"]),
                             ("GET", "/v1/jobs/%s/report" % job["id"]), ("DELETE", "/v1/jobs/" + job["id"])):
            self.assertProblem(self.server.json(method, path, headers=self.h(BOB)), 404)
        code, _, page = self.server.json("GET", "/v1/jobs", headers=self.h(BOB))
        self.assertEqual(code, 200)
        self.assertNotIn(job["id"], [j["id"] for j in page["jobs"]])
        code, _, page = self.server.json("GET", "/v1/jobs", headers=self.h(ALICE))
        self.assertIn(job["id"], [j["id"] for j in page["jobs"]])
        # The unnamed key is its own owner too.
        code, _, page = self.server.json("GET", "/v1/jobs", headers=self.h(ANON_KEY))
        self.assertEqual((code, page["jobs"]), (200, []))

        # Datasets: same bytes, different keys: different ids, each private.
        csv = small_csv(400, seed=9)
        code, _, ds_a = self.server.json("POST", "/v1/datasets", csv, self.h(ALICE, {"Content-Type": "text/csv"}))
        self.assertEqual(code, 201, ds_a)
        code, _, ds_b = self.server.json("POST", "/v1/datasets", csv, self.h(BOB, {"Content-Type": "text/csv"}))
        self.assertEqual(code, 201, ds_b)
        self.assertEqual(ds_a["sha256"], ds_b["sha256"])
        self.assertNotEqual(ds_a["id"], ds_b["id"])
        self.assertEqual(self.server.json("GET", "/v1/datasets/" + ds_a["id"], headers=self.h(ALICE))[0], 200)
        self.assertProblem(self.server.json("GET", "/v1/datasets/" + ds_a["id"], headers=self.h(BOB)), 404)
        # Bob cannot run a job on Alice's dataset either.
        code, _, doc = self.server.submit_spec({"dataset": {"id": ds_a["id"]}}, self.h(BOB))
        self.assertIn(code, (400, 404, 422), doc)

    def test_idempotency_keys_are_per_api_key(self):
        csv = small_csv(300, seed=31)
        code, _, a = self.server.submit_csv(csv, "method=ocid", self.h(ALICE, {"Idempotency-Key": "same"}))
        self.assertEqual(code, 202)
        code, _, b = self.server.submit_csv(csv, "method=ocid", self.h(BOB, {"Idempotency-Key": "same"}))
        self.assertEqual(code, 202)
        self.assertNotEqual(a["id"], b["id"])
        self.server.wait_job(a["id"], 30, headers=self.h(ALICE))
        self.server.wait_job(b["id"], 30, headers=self.h(BOB))


class PerKeyLimit(ServiceTest):
    """--max-jobs-per-key 2 with one worker busy on a long job: the third
    submission of that key is 429 with Retry-After, another key is admitted."""

    @classmethod
    def setUpClass(cls):
        import tempfile
        cls.keydir = tempfile.mkdtemp(prefix="loopid-keys-")
        cls.keyfile = os.path.join(cls.keydir, "keys")
        with open(cls.keyfile, "w") as f:
            f.write("alice:%s\nbob:%s\n" % (ALICE, BOB))
        cls.server = Server(args=("--workers", "1", "--api-keys", cls.keyfile, "--max-jobs-per-key", "2")).start()

    @classmethod
    def tearDownClass(cls):
        super().tearDownClass()
        import shutil
        shutil.rmtree(cls.keydir, ignore_errors=True)

    def test_limit(self):
        a = {"Authorization": "Bearer " + ALICE}
        b = {"Authorization": "Bearer " + BOB}
        # A long job keeps the single worker busy; a short one queues behind it.
        code, _, long_job = self.server.submit_csv(gen_data.closed_loop_csv(100000, seed=3),
                                                   "method=ocid&markov_order=600", a)
        self.assertEqual(code, 202, long_job)
        code, _, queued = self.server.submit_csv(small_csv(300, seed=2), "method=ocid", a)
        self.assertEqual(code, 202)
        resp = self.server.submit_csv(small_csv(300, seed=3), "method=ocid", a)
        self.assertProblem(resp, 429, "api key")
        self.assertTrue(resp[1].get("retry-after", "").isdigit())
        # Another key is not limited by Alice's jobs.
        code, _, other = self.server.submit_csv(small_csv(300, seed=4), "method=ocid", b)
        self.assertEqual(code, 202, other)
        self.assertEqual(self.server.json("DELETE", "/v1/jobs/" + long_job["id"], headers=a)[0], 202)
        self.assertEqual(self.server.wait_job(long_job["id"], 30, headers=a)["status"], "cancelled")
        self.assertEqual(self.server.wait_job(queued["id"], 30, headers=a)["status"], "succeeded")
        self.assertEqual(self.server.wait_job(other["id"], 30, headers=b)["status"], "succeeded")
        # With room again, Alice is admitted.
        code, _, doc = self.server.submit_csv(small_csv(300, seed=5), "method=ocid", a)
        self.assertEqual(code, 202, doc)
        self.server.wait_job(doc["id"], 30, headers=a)


if __name__ == "__main__":
    main()
