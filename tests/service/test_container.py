"""The container build steps, exercised without a Docker engine: the
Dockerfile's shape (Debian bookworm only, multi-stage, non-root, health
check), its package lists known to this Debian's apt, the proxy limits, and
scripts/container-build.sh (the script the image build runs) smoke-testing
the built server."""

import os
import re
import shutil
import subprocess
import tempfile
import unittest

from service_common import ROOT, server_binary

DOCKER = os.path.join(ROOT, "docker")
SCRIPT = os.path.join(ROOT, "scripts", "container-build.sh")


def read(*parts):
    with open(os.path.join(*parts), encoding="utf-8") as f:
        return f.read()


class Container(unittest.TestCase):
    def test_dockerfile_shape(self):
        text = read(DOCKER, "Dockerfile")
        froms = re.findall(r"^FROM\s+(\S+)", text, re.M)
        self.assertGreaterEqual(len(froms), 2, "multi-stage")
        for image in froms:
            self.assertTrue(image.startswith("debian:bookworm"), image)
        runtime = text[text.index("AS runtime"):text.index("AS proxy")]
        self.assertRegex(runtime, r"(?m)^USER\s+loopid")
        self.assertRegex(runtime, r"(?m)^HEALTHCHECK ")
        self.assertIn('CMD ["loopid-server", "--check", "http://127.0.0.1:8080/livez"]', runtime)
        self.assertIn("container-build.sh deps runtime", runtime)
        self.assertIn("container-build.sh build", text)
        # Nothing fetched at build time but Debian packages: no curl|wget|pip|git clone.
        for word in ("curl ", "wget ", "pip ", "git clone", "ADD http"):
            self.assertNotIn(word, text)

    def test_package_lists_are_debian_packages(self):
        if shutil.which("apt-cache") is None:
            self.skipTest("no apt-cache")
        for kind in ("build", "runtime"):
            names = [l.strip() for l in read(DOCKER, "packages-%s.txt" % kind).splitlines()
                     if l.strip() and not l.startswith("#")]
            self.assertTrue(names)
            p = subprocess.run(["apt-cache", "show", "--no-all-versions"] + names, capture_output=True, text=True)
            self.assertEqual(p.returncode, 0, "%s: %s" % (kind, p.stderr))
            found = set(re.findall(r"(?m)^Package: (\S+)", p.stdout))
            self.assertEqual(set(names) - found, set(), kind)

    def test_compose_and_proxy_limits(self):
        compose = read(DOCKER, "compose.yaml")
        for word in ("loopid-data:/var/lib/loopid/data", "target: proxy", "target: runtime", "service_healthy",
                     "LOOPID_API_KEYS: /run/secrets/loopid_api_keys", 'LOOPID_MAX_CLIENT_CONNECTIONS: "0"'):
            self.assertIn(word, compose)
        # The image listens on every address: without keys it must refuse to
        # start (main.cpp), unless told otherwise; compose gives it keys.
        self.assertIn("LOOPID_LISTEN=0.0.0.0:8080", read(DOCKER, "Dockerfile"))
        nginx = read(DOCKER, "nginx.conf")
        self.assertRegex(nginx, r"client_max_body_size\s+256m;")
        self.assertRegex(nginx, r"proxy_read_timeout\s+\d+s;")
        self.assertRegex(nginx, r"client_body_timeout\s+\d+s;")
        self.assertIn("proxy_request_buffering on;", nginx)
        self.assertEqual(nginx.count("{"), nginx.count("}"))

    def test_build_script_smoke(self):
        env = dict(os.environ, BUILD_DIR=os.path.dirname(server_binary()))
        p = subprocess.run(["sh", SCRIPT, "smoke"], capture_output=True, text=True, timeout=120, env=env)
        self.assertEqual(p.returncode, 0, p.stdout + p.stderr)
        self.assertIn("smoke test passed", p.stdout)
        prefix = tempfile.mkdtemp(prefix="loopid-prefix-")
        try:
            p = subprocess.run(["sh", SCRIPT, "install", prefix], capture_output=True, text=True, timeout=60, env=env)
            self.assertEqual(p.returncode, 0, p.stderr)
            p = subprocess.run(["sh", SCRIPT, "smoke", prefix], capture_output=True, text=True, timeout=120, env=env)
            self.assertEqual(p.returncode, 0, p.stdout + p.stderr)
        finally:
            shutil.rmtree(prefix, ignore_errors=True)
        p = subprocess.run(["sh", SCRIPT, "nonsense"], capture_output=True, text=True, timeout=10, env=env)
        self.assertNotEqual(p.returncode, 0)


if __name__ == "__main__":
    unittest.main(verbosity=2)
