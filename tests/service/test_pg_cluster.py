"""The throwaway PostgreSQL cluster the PostgreSQL store's tests run against
(scripts/pg-cluster.sh): it answers at the URL it wrote, listens on 127.0.0.1
only, and has PostgreSQL's default connection limit and the test settings.

Under ctest the fixture `pg` (tests pg.start and pg.stop) runs the cluster and
LOOPID_TEST_PG_DIR names its folder; run by hand without that variable, the
test starts a cluster of its own in a temporary folder and destroys it after.
Standard library only, plus psql."""

import os
import shutil
import socket
import subprocess
import tempfile
import unittest
from urllib.parse import urlsplit

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
SCRIPT = os.path.join(ROOT, "scripts", "pg-cluster.sh")


def psql_program():
    pg_bin = os.environ.get("PG_BIN", "/usr/lib/postgresql/15/bin")
    candidate = os.path.join(pg_bin, "psql")
    return candidate if os.access(candidate, os.X_OK) else (shutil.which("psql") or "psql")


class PgCluster(unittest.TestCase):
    own_dir = None

    @classmethod
    def setUpClass(cls):
        pg_dir = os.environ.get("LOOPID_TEST_PG_DIR")
        if not pg_dir:
            cls.own_dir = tempfile.mkdtemp(prefix="loopid-pg-test-")
            pg_dir = os.path.join(cls.own_dir, "pg")
            p = subprocess.run(["bash", SCRIPT, "start", pg_dir], capture_output=True, text=True, timeout=120)
            if p.returncode != 0:
                raise RuntimeError("pg-cluster.sh start failed:\n" + p.stderr)
        cls.pg_dir = pg_dir
        url_file = os.path.join(pg_dir, "url")
        if not os.path.exists(url_file):
            raise RuntimeError("no %s: the fixture pg (scripts/pg-cluster.sh start) did not run" % url_file)
        with open(url_file, encoding="utf-8") as f:
            cls.url = f.read().strip()

    @classmethod
    def tearDownClass(cls):
        if cls.own_dir:
            subprocess.run(["bash", SCRIPT, "destroy", cls.pg_dir], capture_output=True, timeout=120)
            shutil.rmtree(cls.own_dir, ignore_errors=True)

    def sql(self, query):
        env = {k: v for k, v in os.environ.items() if not k.startswith("PG")}
        env["PGCONNECT_TIMEOUT"] = "5"
        p = subprocess.run([psql_program(), "-X", "-A", "-t", "-v", "ON_ERROR_STOP=1", self.url, "-c", query],
                           capture_output=True, text=True, timeout=10, env=env)
        self.assertEqual(p.returncode, 0, "psql %r: %s" % (query, p.stderr))
        return p.stdout.strip()

    def test_url_shape(self):
        parts = urlsplit(self.url)
        self.assertEqual(parts.scheme, "postgresql")
        self.assertEqual(parts.hostname, "127.0.0.1")
        self.assertEqual(parts.path, "/loopid")
        self.assertTrue(parts.username)
        self.assertIsNone(parts.password)
        self.assertGreater(parts.port, 0)
        # The script prints the same URL it wrote.
        p = subprocess.run(["bash", SCRIPT, "url", self.pg_dir], capture_output=True, text=True, timeout=10)
        self.assertEqual(p.returncode, 0, p.stderr)
        self.assertEqual(p.stdout.strip(), self.url)

    def test_select_1(self):
        self.assertEqual(self.sql("select 1"), "1")
        self.assertEqual(self.sql("select current_database()"), "loopid")

    def test_loopback_only(self):
        self.assertEqual(self.sql("show listen_addresses"), "127.0.0.1")
        self.assertEqual(self.sql("select host(inet_server_addr())"), "127.0.0.1")
        # Nothing answers on the IPv6 loopback at that port.
        port = urlsplit(self.url).port
        if socket.has_ipv6:
            s = socket.socket(socket.AF_INET6, socket.SOCK_STREAM)
            s.settimeout(2)
            try:
                with self.assertRaises(OSError):
                    s.connect(("::1", port))
            finally:
                s.close()

    def test_settings(self):
        self.assertEqual(self.sql("show max_connections"), "100")
        self.assertEqual(self.sql("show fsync"), "off")
        self.assertEqual(self.sql("show server_version_num")[:2], "15")


if __name__ == "__main__":
    unittest.main(verbosity=2)
