"""Hostile and careless requests against a real loopid-server (docs/hardening.md).

Every case asserts the status, that a reply comes at all within a hang bound
(a stuck server is a correctness failure, not a slow one: the bounds are
generous, several times what a healthy server needs), the size of the reply
(an error never echoes the input), and at the end the server's memory
high-water mark (VmHWM) and that it still serves.
The raw-socket helpers send exactly the bytes under test."""

import gzip
import json
import os
import socket
import subprocess
import tempfile
import time
import unittest
import zlib

from service_common import Server, ServiceTest, check_response, small_csv, sqlite_only

HANG = 20.0            # seconds: no case may take longer to be answered or closed
SMALL_REPLY = 4096     # bytes: an error reply never grows with the input
MEMORY_CAP_MB = 400    # high-water mark of the server after every case [MiB]
UPLOAD_MB = 1


def vm_hwm_mb(pid):
    with open("/proc/%d/status" % pid) as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


class Raw:
    """One TCP connection with exact bytes; replies parsed as HTTP/1.1."""

    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=HANG)

    def send(self, data):
        self.sock.sendall(data)
        return self

    def half_close(self):
        self.sock.shutdown(socket.SHUT_WR)
        return self

    def read_all(self, timeout=HANG):
        """Reads until the server closes; returns (bytes, seconds, closed)."""
        start = time.time()
        self.sock.settimeout(timeout)
        out = b""
        closed = False
        try:
            while time.time() - start < timeout:
                chunk = self.sock.recv(65536)
                if not chunk:
                    closed = True
                    break
                out += chunk
        except socket.timeout:
            pass
        except ConnectionResetError:
            closed = True
        self.sock.close()
        return out, time.time() - start, closed

    def read_responses(self, count, timeout=HANG):
        """Reads `count` complete responses (Content-Length framed)."""
        start = time.time()
        self.sock.settimeout(timeout)
        buf = b""
        replies = []
        while len(replies) < count and time.time() - start < timeout:
            parsed = parse_responses(buf)
            if len(parsed) >= count:
                return parsed[:count]
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                break
            if not chunk:
                break
            buf += chunk
        return parse_responses(buf)


def parse_responses(buf):
    """[(status, headers, body)] of the complete responses in buf."""
    out = []
    while True:
        end = buf.find(b"\r\n\r\n")
        if end < 0:
            return out
        head = buf[:end].decode("latin-1").split("\r\n")
        status = int(head[0].split()[1])
        headers = {}
        for line in head[1:]:
            k, _, v = line.partition(":")
            headers[k.strip().lower()] = v.strip()
        n = int(headers.get("content-length", "0"))
        if len(buf) < end + 4 + n:
            return out
        out.append((status, headers, buf[end + 4:end + 4 + n]))
        buf = buf[end + 4 + n:]


def check_first(data, reply):
    """Validates the reply to the first request of `data` against the OpenAPI document."""
    line = data.split(b"\r\n", 1)[0].decode("latin-1").split(" ")
    if len(line) == 3 and line[2] == "HTTP/1.1":
        check_response(line[0], line[1], reply[0], reply[1], reply[2])


def post(path, body, content_type, extra=b""):
    return (b"POST " + path.encode() + b" HTTP/1.1\r\nHost: x\r\nContent-Type: " + content_type.encode() +
            b"\r\nContent-Length: " + str(len(body)).encode() + b"\r\n" + extra + b"\r\n" + body)


def multipart(parts, boundary="B0undary"):
    out = b""
    for name, content in parts:
        out += (b"--" + boundary.encode() + b"\r\nContent-Disposition: form-data; name=\"" + name + b"\"\r\n\r\n" +
                content + b"\r\n")
    return out + b"--" + boundary.encode() + b"--\r\n", "multipart/form-data; boundary=" + boundary


def nested(depth, leaf=b"1"):
    return b'{"a":' * depth + leaf + b"}" * depth


def random_prior(states):
    """A stable diagonal prior of `states` states, SISO, as model JSON."""
    A = [[(0.5 if i == j else 0.0) for j in range(states)] for i in range(states)]
    return {"model": {"dt": 0.01, "A": A, "B": [[1.0] for _ in range(states)], "C": [[1.0] * states], "D": [[0.0]]}}


class HostileRequests(ServiceTest):
    SERVER_ARGS = ("--workers", "1", "--max-upload-mb", str(UPLOAD_MB), "--http-threads", "12",
                   "--header-timeout", "2", "--max-client-connections", "6", "--max-model-states", "50",
                   "--max-order", "20", "--read-timeout", "5")

    def setUp(self):
        self.pid = self.server.proc.pid

    def tearDown(self):
        hwm = vm_hwm_mb(self.pid)
        self.assertLess(hwm, MEMORY_CAP_MB, "server memory high-water %.0f MiB" % hwm)
        status, _, _ = self.server.request("GET", "/livez", timeout=HANG)
        self.assertEqual(status, 200, "server stopped serving")

    # ---- helpers ------------------------------------------------------------

    def exchange(self, data, half_close=True):
        conn = Raw(self.server.port).send(data)
        if half_close:
            conn.half_close()
        raw, seconds, closed = conn.read_all()
        self.assertLess(seconds, HANG, "no reply within %s s" % HANG)
        replies = parse_responses(raw)
        self.assertTrue(replies, "no complete reply; got %r" % raw[:200])
        check_first(data, replies[0])
        return replies, raw, closed

    def expect(self, data, status, slug=None, max_bytes=SMALL_REPLY, field=None):
        replies, raw, _ = self.exchange(data)
        code, headers, body = replies[0]
        self.assertEqual(code, status, body[:500])
        self.assertLess(len(raw), max_bytes, "reply of %d bytes" % len(raw))
        if status >= 400:
            self.assertTrue(headers.get("content-type", "").startswith("application/problem+json"), headers)
            doc = json.loads(body)
            if slug:
                self.assertEqual(doc["type"], "urn:loopid:problem:" + slug, doc)
            if field:
                self.assertIn(field, json.dumps(doc.get("errors", [])), doc)
            return doc
        return json.loads(body) if body else None

    def job_count(self):
        status, _, doc = self.server.json("GET", "/v1/jobs?page_size=200")
        self.assertEqual(status, 200)
        return len(doc["jobs"])

    # ---- crash: deep nesting -------------------------------------------------

    def test_01_json_body_nested_50000(self):
        self.expect(post("/v1/jobs", nested(50000), "application/json"), 400, "invalid-input", field="a.a.a")

    def test_02_spec_part_nested_50000(self):
        body, ctype = multipart([(b"data", small_csv().encode()), (b"spec", nested(50000))])
        self.expect(post("/v1/jobs", body, ctype), 400, "invalid-input")

    def test_03_prior_part_nested_50000(self):
        body, ctype = multipart([(b"data", small_csv().encode()), (b"prior", b"[" * 50000 + b"]" * 50000)])
        self.expect(post("/v1/jobs", body, ctype), 400, "invalid-input")

    def test_04_nested_20000_memory(self):
        self.expect(post("/v1/jobs", b"[" * 20000 + b"]" * 20000, "application/json"), 400, "invalid-input")
        self.assertLess(vm_hwm_mb(self.pid), 200)

    def test_05_depth_65_rejected_depth_64_parsed(self):
        doc = self.expect(post("/v1/jobs", b"[" * 65 + b"]" * 65, "application/json"), 400, "invalid-input")
        self.assertIn("nested deeper than 64", json.dumps(doc))
        doc = self.expect(post("/v1/jobs", b"[" * 64 + b"]" * 64, "application/json"), 400, "invalid-input")
        self.assertIn("must be a JSON object", json.dumps(doc))

    def test_06_dataset_upload_nested(self):
        self.expect(post("/v1/datasets", nested(30000), "application/json"), 400, "invalid-input")

    # ---- memory: encoded bodies --------------------------------------------

    def test_07_gzip_bomb_capped(self):
        bomb = gzip.compress(b"0" * (100 * 1024 * 1024))
        self.assertLess(len(bomb), 200 * 1024)
        self.expect(post("/v1/jobs", bomb, "text/csv", b"Content-Encoding: gzip\r\n"), 413, "too-large")
        self.assertLess(vm_hwm_mb(self.pid), 200)

    def test_08_deflate_bomb_capped(self):
        bomb = zlib.compress(b"1," * (30 * 1024 * 1024), 9)
        self.expect(post("/v1/datasets", bomb, "text/csv", b"Content-Encoding: deflate\r\n"), 413, "too-large")

    def test_09_gzip_multipart_bomb_capped(self):
        body, ctype = multipart([(b"data", b"0" * (8 * 1024 * 1024))])
        self.expect(post("/v1/jobs", gzip.compress(body), ctype, b"Content-Encoding: gzip\r\n"), 413, "too-large")

    def test_10_gzip_valid_upload_accepted(self):
        body = gzip.compress(small_csv().encode())
        doc = self.expect(post("/v1/jobs", body, "text/csv", b"Content-Encoding: gzip\r\n"), 202)
        self.assertIn(doc["status"], ("queued", "running"))

    def test_11_unknown_encoding_415(self):
        self.expect(post("/v1/jobs", b"abc", "text/csv", b"Content-Encoding: compress\r\n"), 415,
                    "unsupported-media-type")

    def test_12_corrupt_gzip_400(self):
        self.expect(post("/v1/jobs", b"\x1f\x8b\x08garbage" * 10, "text/csv", b"Content-Encoding: gzip\r\n"), 400,
                    "invalid-request")

    # ---- framing -------------------------------------------------------------

    def test_13_length_and_chunked_conflict(self):
        data = (b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nContent-Length: 5\r\n"
                b"Transfer-Encoding: chunked\r\n\r\n" + b"100000\r\n" + b"x" * 4096)
        replies, raw, closed = self.exchange(data, half_close=False)
        self.assertEqual(replies[0][0], 400)
        self.assertTrue(closed, "the connection must close after conflicting framing")

    def test_14_chunked_411(self):
        data = (b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nTransfer-Encoding: chunked\r\n\r\n"
                b"5\r\nt,u,y\r\n0\r\n\r\n")
        self.expect(data, 411, "length-required")

    def test_15_post_without_length_creates_nothing(self):
        before = self.job_count()
        data = b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\n\r\n" + small_csv().encode()
        self.expect(data, 411, "length-required")
        self.assertEqual(self.job_count(), before)

    def test_16_two_content_lengths(self):
        data = (b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nContent-Length: 3\r\n"
                b"Content-Length: 30\r\n\r\nabc")
        self.expect(data, 400)

    def test_17_bad_content_length(self):
        for length in (b"12abc", b"-5", b"+3", b" 3 4"):
            data = (b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nContent-Length: " + length +
                    b"\r\n\r\nabc")
            self.expect(data, 400)

    def test_18_oversize_body_is_not_parsed_as_requests(self):
        smuggled = b"GET /livez HTTP/1.1\r\nHost: x\r\n\r\n" * 100
        body = smuggled + b"x" * (UPLOAD_MB * 1024 * 1024)
        replies, raw, closed = self.exchange(post("/v1/jobs", body, "text/csv"), half_close=False)
        self.assertEqual([r[0] for r in replies], [413], "the body of a rejected upload was served as requests")
        self.assertTrue(closed)

    def test_19_rejected_auth_less_body_not_smuggled(self):
        smuggled = b"GET /livez HTTP/1.1\r\nHost: x\r\n\r\n"
        data = (b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-www-form-urlencoded\r\n"
                b"Content-Length: %d\r\n\r\n" % len(smuggled)) + smuggled
        replies, _, closed = self.exchange(data, half_close=False)
        self.assertEqual([r[0] for r in replies], [415])
        self.assertTrue(closed)

    def test_20_get_with_body_rejected(self):
        smuggled = b"DELETE /v1/jobs/job_00000000000000000000000000000000 HTTP/1.1\r\nHost: x\r\n\r\n"
        data = b"GET /livez HTTP/1.1\r\nHost: x\r\nContent-Length: %d\r\n\r\n" % len(smuggled) + smuggled
        replies, _, closed = self.exchange(data, half_close=False)
        self.assertEqual([r[0] for r in replies], [400])
        self.assertTrue(closed)

    def test_21_pipelined_gets_all_answered_in_order(self):
        conn = Raw(self.server.port)
        conn.send(b"GET /livez HTTP/1.1\r\nHost: x\r\n\r\nGET /readyz HTTP/1.1\r\nHost: x\r\n\r\n"
                  b"GET /nope HTTP/1.1\r\nHost: x\r\n\r\n")
        replies = conn.read_responses(3)
        conn.sock.close()
        self.assertEqual([r[0] for r in replies], [200, 200, 404])
        for (method, target), reply in zip([("GET", "/livez"), ("GET", "/readyz"), ("GET", "/nope")], replies):
            check_response(method, target, *reply)
        self.assertEqual(json.loads(replies[1][2])["status"], "ready")

    def test_22_pipelined_posts_each_answered(self):
        before = self.job_count()
        one = post("/v1/jobs", small_csv(seed=5).encode(), "text/csv")
        two = post("/v1/jobs", small_csv(seed=6).encode(), "text/csv")
        conn = Raw(self.server.port).send(one + two)
        replies = conn.read_responses(2)
        conn.sock.close()
        self.assertEqual([r[0] for r in replies], [202, 202])
        for reply in replies:
            check_response("POST", "/v1/jobs", *reply)
        ids = {json.loads(r[2])["id"] for r in replies}
        self.assertEqual(len(ids), 2)
        self.assertEqual(self.job_count(), before + 2)

    def test_23_half_closed_post_gets_its_reply(self):
        replies, _, _ = self.exchange(post("/v1/jobs", small_csv(seed=7).encode(), "text/csv"), half_close=True)
        self.assertEqual(replies[0][0], 202)

    # ---- numbers that do not fit -------------------------------------------

    def spec(self, **fields):
        spec = {"dataset": {"csv": small_csv()}}
        spec.update(fields)
        return json.dumps(spec).encode()

    def test_24_overflowing_number_in_spec(self):
        body = self.spec().replace(b'{"dataset"', b'{"timeout_s": 1e309, "dataset"')
        self.expect(post("/v1/jobs", body, "application/json"), 400, "invalid-input", field="timeout_s")

    def test_25_400_digit_integer(self):
        body = self.spec().replace(b'{"dataset"', b'{"order": ' + b"9" * 400 + b', "dataset"')
        self.expect(post("/v1/jobs", body, "application/json"), 400, "invalid-input", field="order")

    def test_26_negative_overflow(self):
        body = self.spec().replace(b'{"dataset"', b'{"markov_order": -1e400, "dataset"')
        self.expect(post("/v1/jobs", body, "application/json"), 400, "invalid-input", field="markov_order")

    def test_27_overflow_in_dataset_json(self):
        body = b'{"dt": 0.01, "signals": {"u1": [1, 2, 1e999], "y1": [1, 2, 3]}}'
        self.expect(post("/v1/datasets", body, "application/json"), 400, "invalid-input", field="signals.u1[2]")

    def test_28_overflow_in_prior_part(self):
        prior = b'{"model": {"dt": 0.01, "A": [[1e309]], "B": [[1]], "C": [[1]], "D": [[0]]}}'
        body, ctype = multipart([(b"data", small_csv().encode()), (b"prior", prior)])
        self.expect(post("/v1/jobs", body, ctype), 400, "invalid-input", field="model.A[0][0]")

    def test_29_repeated_key(self):
        body = self.spec().replace(b'{"dataset"', b'{"order": 2, "order": 3, "dataset"')
        self.expect(post("/v1/jobs", body, "application/json"), 400, "invalid-input", field="order")

    # ---- amplification -------------------------------------------------------

    def test_30_nul_cell_not_echoed(self):
        body = b"t,u1,y1\n0," + b"\0" * (900 * 1024) + b",1\n"
        doc = self.expect(post("/v1/jobs", body, "text/csv"), 400, "invalid-input")
        self.assertIn("921600 bytes", json.dumps(doc))

    def test_31_huge_column_name(self):
        body = b"t,u1," + b"y" * (900 * 1024) + b"\n0,1,2\n"
        self.expect(post("/v1/datasets", body, "text/csv"), 400, "invalid-input")

    def test_32_huge_unknown_key(self):
        body = self.spec().replace(b'{"dataset"', b'{"' + b"k" * (900 * 1024) + b'": 1, "dataset"')
        self.expect(post("/v1/jobs", body, "application/json"), 400)

    def test_33_huge_part_name(self):
        body, ctype = multipart([(b"d" * 6000, b"x")])
        replies, raw, _ = self.exchange(post("/v1/jobs", body, ctype))
        self.assertIn(replies[0][0], (400,))
        self.assertLess(len(raw), SMALL_REPLY)

    def test_34_huge_bad_json_token(self):
        body = b'{"dataset": "' + b"\x01" * (900 * 1024) + b'"}'
        self.expect(post("/v1/jobs", body, "application/json"), 400, "invalid-input")

    def test_35_many_bad_cells_bounded(self):
        body = b"t,u1,y1\n" + b"".join(b"%d,a,b\n" % k for k in range(50000))
        self.expect(post("/v1/jobs", body, "text/csv"), 400, "invalid-input")

    def test_35b_ragged_row_with_unterminated_quote_answers(self):
        # (Found by fuzz_http: the cell count of a ragged row never ended.)
        self.expect(post("/v1/datasets", b't,u1,y1\n0,1,2,3,"4\n', "text/csv"), 400, "invalid-input")

    def test_35c_frf_column_index_beyond_int(self):
        # (Found by fuzz_csv: the index overflowed std::stoi, answered 500.)
        body = b'{"method": "frequency", "dt": 0.1, "dataset": {"csv": "f,G1_99999999999_re\\n1,2\\n"}}'
        self.expect(post("/v1/jobs", body, "application/json"), 400, "invalid-input")

    # ---- limits for priors and orders -----------------------------------------

    def test_36_prior_too_many_states(self):
        spec = {"dataset": {"csv": small_csv()}, "prior_model": random_prior(60)}
        doc = self.expect(post("/v1/jobs", json.dumps(spec).encode(), "application/json"), 422, "limit-exceeded",
                          field="prior_model")
        self.assertIn("--max-model-states", doc["detail"])

    def test_37_prior_at_the_limit_accepted(self):
        spec = {"dataset": {"csv": small_csv()}, "prior_model": random_prior(50), "diagnose": False}
        self.expect(post("/v1/jobs", json.dumps(spec).encode(), "application/json"), 202, max_bytes=1 << 20)

    def test_38_order_above_limit(self):
        self.expect(post("/v1/jobs", self.spec(order=30), "application/json"), 422, "limit-exceeded", field="order")

    # ---- starvation: slow clients --------------------------------------------

    def test_39_silent_connection_gets_408(self):
        conn = Raw(self.server.port)
        raw, seconds, closed = conn.read_all(timeout=HANG)
        self.assertTrue(closed)
        self.assertLess(seconds, 2 + 3, "header deadline of 2 s")
        self.assertEqual(parse_responses(raw)[0][0], 408)

    def test_40_slowloris_does_not_starve_others(self):
        slow = []
        try:
            for _ in range(10):  # more than --max-client-connections (6) and most of the 12 threads
                c = Raw(self.server.port)
                c.send(b"GET /livez HTTP/1.1\r\n")
                slow.append(c)
            for _ in range(3):
                for c in slow:
                    try:
                        c.send(b"X-Slow: 1\r\n")
                    except OSError:
                        pass
                time.sleep(0.3)
            # Another client (loopback too, so over the cap it gets a 503 at once; never a hang).
            start = time.time()
            status = None
            while time.time() - start < 8:
                try:
                    status, _, _ = self.server.request("GET", "/livez", timeout=3)
                except OSError:
                    status = None
                if status == 200:
                    break
                time.sleep(0.2)
            self.assertEqual(status, 200, "/livez starved by slow connections")
            self.assertLess(time.time() - start, 8)
        finally:
            codes = []
            for c in slow:
                raw, seconds, closed = c.read_all(timeout=HANG)
                self.assertTrue(closed, "a slow connection was never closed")
                replies = parse_responses(raw)
                codes.append(replies[0][0] if replies else None)
            self.assertTrue(all(code in (408, 503) for code in codes), codes)
            self.assertIn(408, codes)
            self.assertIn(503, codes)

    def test_41_over_cap_connection_503_with_retry_after(self):
        held = [Raw(self.server.port) for _ in range(6)]
        try:
            # The server counts a connection once a thread has taken it: on a
            # loaded machine that can take longer than a fixed pause, so the
            # probe is repeated (at most 5 s) until the held ones are counted.
            deadline = time.time() + 5
            while True:
                time.sleep(0.3)
                replies, _, closed = self.exchange(b"GET /livez HTTP/1.1\r\nHost: x\r\n\r\n", half_close=False)
                if replies and replies[0][0] == 503 or time.time() > deadline:
                    break
            self.assertEqual(replies[0][0], 503)
            self.assertEqual(json.loads(replies[0][2])["type"], "urn:loopid:problem:too-many-connections")
            self.assertIn("retry-after", replies[0][1])
            self.assertTrue(closed)
        finally:
            for c in held:
                c.sock.close()
        time.sleep(0.5)

    def test_42_slow_body_closed(self):
        conn = Raw(self.server.port)
        conn.send(b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: text/csv\r\nContent-Length: 1000\r\n\r\nt,u")
        raw, seconds, closed = conn.read_all(timeout=HANG)
        self.assertTrue(closed)
        self.assertLess(seconds, 2 + 1 + 3)

    # ---- replies that tell the client to come back close the connection ------

    def test_43_retry_after_closes(self):
        status, headers, doc = self.server.submit_csv(small_csv(seed=9))
        self.assertEqual(status, 202)
        replies, _, closed = self.exchange(
            b"GET /v1/jobs/%s/result HTTP/1.1\r\nHost: x\r\n\r\n" % doc["id"].encode(), half_close=False)
        code, hdrs, _ = replies[0]
        if code == 409:  # still queued or running: Retry-After, and the connection ends with it
            self.assertIn("retry-after", hdrs)
            self.assertEqual(hdrs.get("connection"), "close")
            self.assertTrue(closed)
        else:
            self.assertEqual(code, 200)


class MetricsAuth(unittest.TestCase):
    def test_metrics_need_a_key_when_keys_are_on(self):
        keydir = tempfile.mkdtemp(prefix="loopid-keys-")
        keyfile = os.path.join(keydir, "keys")
        with open(keyfile, "w") as f:
            f.write("ops:k-ops-0123456789\n")
        os.chmod(keyfile, 0o600)
        server = Server(args=("--workers", "1", "--api-keys", keyfile)).start()
        try:
            status, headers, _ = server.request("GET", "/metrics")
            self.assertEqual(status, 401)
            self.assertIn("www-authenticate", headers)
            status, _, body = server.request("GET", "/metrics", headers={"Authorization": "Bearer k-ops-0123456789"})
            self.assertEqual(status, 200)
            self.assertIn(b"loopid_", body)
            self.assertEqual(server.request("GET", "/livez")[0], 200)  # probes stay open
        finally:
            server.stop()
            server.cleanup()


class AnonymousListen(unittest.TestCase):
    def run_server(self, env):
        from service_common import server_binary
        e = {k: v for k, v in os.environ.items() if not k.startswith("LOOPID_")}
        e.update(env)
        d = tempfile.mkdtemp(prefix="loopid-anon-")
        return subprocess.run([server_binary(), "--listen", "0.0.0.0:0", "--store", "sqlite:" + d + "/s.db",
                               "--workers", "1"], env=e, capture_output=True, timeout=HANG, input=b"")

    def test_refuses_non_loopback_without_keys(self):
        done = self.run_server({})
        self.assertEqual(done.returncode, 2)
        self.assertIn(b"LOOPID_ALLOW_ANONYMOUS", done.stderr)

    def test_allowed_when_asked(self):
        from service_common import server_binary
        d = tempfile.mkdtemp(prefix="loopid-anon-")
        e = {k: v for k, v in os.environ.items() if not k.startswith("LOOPID_")}
        e["LOOPID_ALLOW_ANONYMOUS"] = "1"
        proc = subprocess.Popen([server_binary(), "--listen", "0.0.0.0:0", "--store", "sqlite:" + d + "/s.db",
                                 "--workers", "1"], env=e, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        try:
            line = proc.stdout.readline()
            self.assertTrue(line.startswith(b"listening on http://"), line)
        finally:
            proc.terminate()
            proc.wait(timeout=HANG)
            proc.stdout.close()


class DiskFull(unittest.TestCase):
    """The store's files cannot grow (RLIMIT_FSIZE set on the running server
    with prlimit, below the size its files have): writes answer 503
    store-unavailable with Retry-After, /readyz answers 503 (its probe write
    fails too), nothing is half-stored; once the limit is lifted, /readyz is
    200 again and submissions succeed."""

    @sqlite_only("the file size limit applies to the SQLite file; PostgreSQL's outage is test_replicas.py's")
    def test_disk_full_503_then_recovers(self):
        server = Server(args=("--workers", "1")).start()
        try:
            status, _, doc = server.submit_csv(small_csv(seed=12))
            self.assertEqual(status, 202, doc)
            self.assertEqual(server.wait_job(doc["id"])["status"], "succeeded")
            before = len(server.json("GET", "/v1/jobs")[2]["jobs"])
            subprocess.run(["prlimit", "--pid", str(server.proc.pid), "--fsize=1024:unlimited"], check=True)
            status, headers, doc = server.submit_csv(small_csv(samples=5000, seed=13))
            self.assertEqual(status, 503, doc)
            self.assertEqual(doc["type"], "urn:loopid:problem:store-unavailable", doc)
            self.assertIn("retry-after", headers)
            status, headers, doc = server.json("POST", "/v1/datasets", small_csv(samples=5000, seed=14),
                                               {"Content-Type": "text/csv"})
            self.assertEqual(status, 503, doc)
            self.assertEqual(server.request("GET", "/readyz")[0], 503)
            self.assertEqual(server.request("GET", "/livez")[0], 200)
            subprocess.run(["prlimit", "--pid", str(server.proc.pid), "--fsize=unlimited:unlimited"], check=True)
            deadline = time.time() + HANG
            while time.time() < deadline and server.request("GET", "/readyz")[0] != 200:
                time.sleep(0.2)
            self.assertEqual(server.request("GET", "/readyz")[0], 200)
            self.assertEqual(len(server.json("GET", "/v1/jobs")[2]["jobs"]), before, "a rejected job was kept")
            status, _, doc = server.submit_csv(small_csv(seed=15))
            self.assertEqual(status, 202, doc)
            self.assertEqual(server.wait_job(doc["id"])["status"], "succeeded")
        finally:
            server.stop()
            server.cleanup()


if __name__ == "__main__":
    unittest.main(verbosity=2)
