"""The container build steps, exercised without a Docker engine: the
Dockerfile's shape (Debian bookworm only, multi-stage, non-root, health
check), its package lists known to this Debian's apt, the proxy limits,
scripts/container-build.sh (the script the image build runs) smoke-testing
the built server, and the replicas' compose file (three servers on one
PostgreSQL store behind the proxy) read statically."""

import os
import re
import shutil
import subprocess
import tempfile
import unittest
from urllib.parse import urlsplit

from service_common import ROOT, server_binary

DOCKER = os.path.join(ROOT, "docker")
SCRIPT = os.path.join(ROOT, "scripts", "container-build.sh")


def read(*parts):
    with open(os.path.join(*parts), encoding="utf-8") as f:
        return f.read()


def apt_install_names(dockerfile):
    """The package names of every `apt-get install` in a Dockerfile."""
    text = dockerfile.replace("\\\n", " ")
    names = []
    for args in re.findall(r"apt-get\s+install\s+([^&;|\n]*)", text):
        names += [word for word in args.split() if not word.startswith("-")]
    return names


def environment(service):
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return env


def nginx_without_upstream(text):
    """nginx.conf's directives, comments and the upstream block left out."""
    text = re.sub(r"(?m)^\s*#.*$", "", text)
    text = re.sub(r"upstream\s+loopid\s*\{[^}]*\}", "", text)
    return [line.strip() for line in text.splitlines() if line.strip()]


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

    def assertDebianPackages(self, names, what):
        if shutil.which("apt-cache") is None:
            return
        p = subprocess.run(["apt-cache", "show", "--no-all-versions"] + names, capture_output=True, text=True)
        self.assertEqual(p.returncode, 0, "%s: %s" % (what, p.stderr))
        found = set(re.findall(r"(?m)^Package: (\S+)", p.stdout))
        self.assertEqual(set(names) - found, set(), what)

    def test_replicas_compose(self):
        try:
            import yaml
        except ImportError:
            self.skipTest("no python3-yaml")
        doc = yaml.safe_load(read(DOCKER, "compose.replicas.yaml"))
        services = doc["services"]
        replicas = sorted(name for name in services if name.startswith("loopid"))
        self.assertEqual(replicas, ["loopid-1", "loopid-2", "loopid-3"])
        self.assertIn("loopid_pgpass", doc["secrets"])
        self.assertEqual(doc["secrets"]["loopid_pgpass"]["file"], "./pgpass")
        self.assertIn("docker/pgpass", read(ROOT, ".gitignore").split())

        for name in replicas:
            service = services[name]
            self.assertEqual(service["build"]["dockerfile"], "docker/Dockerfile", name)
            self.assertEqual(service["build"]["target"], "runtime", name)
            env = environment(service)
            url = urlsplit(env["LOOPID_STORE"])
            self.assertEqual(url.scheme, "postgresql", name)
            self.assertEqual((url.hostname, url.port, url.path, url.username), ("postgres", 5432, "/loopid", "loopid"),
                             name)
            self.assertIsNone(url.password, "%s: the password belongs in PGPASSFILE, not the URL" % name)
            self.assertEqual(env["PGPASSFILE"], "/run/secrets/loopid_pgpass", name)
            self.assertIn("loopid_pgpass", service["secrets"], name)
            self.assertEqual(env["LOOPID_API_KEYS"], "/run/secrets/loopid_api_keys", name)
            self.assertEqual(env["LOOPID_MAX_CLIENT_CONNECTIONS"], "0", name)
            # The store is the database: no volume (shared or not) for a SQLite file.
            self.assertEqual(service.get("volumes", []), [], name)
            self.assertTrue(service.get("read_only"), name)
            self.assertEqual(service["depends_on"]["postgres"]["condition"], "service_healthy", name)

        postgres = services["postgres"]
        self.assertEqual(postgres["build"]["dockerfile"], "docker/Dockerfile.postgres")
        self.assertIn("pg_isready", " ".join(postgres["healthcheck"]["test"]))
        self.assertIn("loopid_pgpass", postgres["secrets"])
        self.assertNotIn("ports", postgres, "the database is reached on the compose network only")
        self.assertTrue(any(v.endswith(":/var/lib/postgresql/data") for v in postgres["volumes"]))

        proxy = services["proxy"]
        self.assertEqual(proxy["build"]["target"], "proxy")
        self.assertIn("./nginx.replicas.conf:/etc/nginx/nginx.conf:ro", proxy["volumes"])
        self.assertEqual({name: d["condition"] for name, d in proxy["depends_on"].items()},
                         {name: "service_healthy" for name in replicas})

        nginx = read(DOCKER, "nginx.replicas.conf")
        upstream = re.search(r"upstream\s+loopid\s*\{([^}]*)\}", nginx).group(1)
        servers = re.findall(r"(?m)^\s*server\s+(\S+?)(?:\s[^;]*)?;", upstream)
        self.assertEqual(servers, ["%s:8080" % name for name in replicas])
        # Everything else as in nginx.conf: the same limits.
        self.assertEqual(nginx_without_upstream(nginx), nginx_without_upstream(read(DOCKER, "nginx.conf")))
        self.assertEqual(nginx.count("{"), nginx.count("}"))

        dockerfile = read(DOCKER, "Dockerfile.postgres")
        froms = re.findall(r"(?m)^FROM\s+(\S+)", dockerfile)
        self.assertTrue(froms)
        for image in froms:
            self.assertTrue(image.startswith("debian:bookworm"), image)
        names = apt_install_names(dockerfile)
        self.assertIn("postgresql-15", names)
        self.assertDebianPackages(names, "Dockerfile.postgres")
        self.assertRegex(dockerfile, r"(?m)^HEALTHCHECK ")
        for word in ("curl ", "wget ", "pip ", "git clone", "ADD http"):
            self.assertNotIn(word, dockerfile)
        for source in re.findall(r"(?m)^COPY\s+(\S+)", dockerfile):
            self.assertTrue(os.path.exists(os.path.join(ROOT, source)), source)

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
