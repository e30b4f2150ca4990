"""Bounded concurrency: 500 submissions at concurrency 32 against 2 workers
and a queue of 8. Every accepted job finishes; every rejection is a 503 or
429 with Retry-After; there is no other 5xx; the server stays healthy."""

import collections
import concurrent.futures
import time

from service_common import ServiceTest, main, small_csv

SUBMISSIONS = 500
CONCURRENCY = 32


class Load(ServiceTest):
    SERVER_ARGS = ("--workers", "2", "--queue-size", "8", "--http-threads", "48")

    def test_overload(self):
        bodies = [small_csv(300, seed=1000 + i) for i in range(SUBMISSIONS)]

        def submit(i):
            code, headers, doc = self.server.submit_csv(bodies[i], "method=ocid")
            return i, code, headers, doc

        t0 = time.time()
        with concurrent.futures.ThreadPoolExecutor(CONCURRENCY) as pool:
            results = list(pool.map(submit, range(SUBMISSIONS)))
        elapsed = time.time() - t0
        codes = collections.Counter(code for _, code, _, _ in results)
        accepted = [doc["id"] for _, code, _, doc in results if code == 202]
        for i, code, headers, doc in results:
            self.assertIn(code, (202, 429, 503), (i, code, doc))
            if code in (429, 503):
                self.assertTrue(headers.get("retry-after", "").isdigit(), headers)
                self.assertEqual(doc["status"], code)
        self.assertGreater(len(accepted), 0)
        print("\n%d submissions in %.1f s: %s" % (SUBMISSIONS, elapsed, dict(codes)))

        def finish(job_id):
            return self.server.wait_job(job_id, 120)

        with concurrent.futures.ThreadPoolExecutor(16) as pool:
            finished = list(pool.map(finish, accepted))
        states = collections.Counter(d["status"] for d in finished)
        self.assertEqual(states, collections.Counter({"succeeded": len(accepted)}), states)
        self.assertEqual(len(set(accepted)), len(accepted))

        # Store and metrics agree; no 5xx but the 503s.
        _, _, raw = self.server.request("GET", "/metrics")
        text = raw.decode()
        self.assertIn('loopid_jobs{state="succeeded"} %d' % len(accepted), text)
        self.assertIn('loopid_jobs{state="queued"} 0', text)
        for line in text.splitlines():
            if line.startswith("loopid_http_requests_total{") and 'code="5' in line:
                self.assertIn('code="503"', line)
        self.assertEqual(self.server.request("GET", "/readyz")[0], 200)


if __name__ == "__main__":
    main()
