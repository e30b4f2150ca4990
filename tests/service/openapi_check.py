"""Checks HTTP responses against api/openapi.yaml.

`check(method, target, status, headers, body)` fails (OpenApiMismatch, an
AssertionError naming the method, path, status and what is wrong) unless

1. the path matches one of the spec's paths and the method is declared
   there (a request to any other route may only be answered by the
   server's 404 `not-found` problem, which the spec's description promises);
2. the status is declared for that operation (exactly, or as a `4XX`-style
   range, or as `default`);
3. the Content-Type is one of the media types declared for that status (no
   body at all when none is declared);
4. a JSON or `+json` body validates against the declared schema.

The OpenAPI 3.0 schemas are translated to JSON Schema draft 4 (the draft
OpenAPI 3.0 is based on): `nullable: true` adds "null" to the type (and to
an enum, and to the alternatives of allOf/anyOf/oneOf/$ref siblings);
`$ref: '#/components/schemas/X'` becomes `#/definitions/X`; the annotations
JSON Schema has not (readOnly, writeOnly, example, discriminator, xml,
externalDocs, deprecated, x-*) are dropped; additionalProperties stays as
written. Formats are annotations except `date-time` (RFC 3339). The spec is
read once and each compiled validator is cached.

`install()` puts the check into every urllib request of this process (the
service tests' helpers and the project's Python client both use urllib);
`run_script(...)` runs a Python script (the client's CLI) with the check
installed in the child too. Standard library + PyYAML + jsonschema 4.10
(Debian's python3-yaml, python3-jsonschema) only.
"""

import atexit
import io
import json
import os
import re
import runpy
import subprocess
import sys
import tempfile
import threading
import urllib.parse
import urllib.request
import urllib.response

try:
    import jsonschema
    import yaml
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError("%s: the service tests validate responses with python3-yaml and python3-jsonschema; "
                      "run scripts/install-test-deps.sh" % e) from None

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC_PATH = os.path.join(ROOT, "api", "openapi.yaml")
RECORD_ENV = "LOOPID_OPENAPI_RECORD"  # a child's file of checked responses (run_script)

# OpenAPI 3.0 schema keywords JSON Schema has not, or means otherwise: dropped.
DROPPED = {"nullable", "readOnly", "writeOnly", "example", "discriminator", "xml", "externalDocs", "deprecated"}
SCHEMA_MAPS = ("properties", "patternProperties")
SCHEMA_LISTS = ("allOf", "anyOf", "oneOf")
SCHEMA_VALUES = ("items", "not", "additionalProperties")
RFC3339 = re.compile(r"^\d{4}-\d{2}-\d{2}[Tt]\d{2}:\d{2}:\d{2}(\.\d+)?([Zz]|[+-]\d{2}:\d{2})$")


class OpenApiMismatch(AssertionError):
    pass


def to_json_schema(node):
    """One OpenAPI 3.0 schema object as JSON Schema draft 4."""
    if not isinstance(node, dict):
        return node  # additionalProperties: true/false
    out = {}
    for key, value in node.items():
        if key in DROPPED or key.startswith("x-"):
            continue
        if key == "$ref":
            prefix = "#/components/schemas/"
            if not value.startswith(prefix):
                raise ValueError("schema $ref %r does not name a component schema" % value)
            out[key] = "#/definitions/" + value[len(prefix):]
        elif key in SCHEMA_MAPS:
            out[key] = {name: to_json_schema(s) for name, s in value.items()}
        elif key in SCHEMA_LISTS:
            out[key] = [to_json_schema(s) for s in value]
        elif key in SCHEMA_VALUES:
            out[key] = to_json_schema(value)
        else:
            out[key] = value
    return with_null(out) if node.get("nullable") is True else out


def with_null(schema):
    """`nullable: true`: null is valid besides what the schema allows."""
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        schema["type"] = types + ["null"]
    if "enum" in schema:
        schema["enum"] = list(schema["enum"]) + [None]
    composed = {k: schema.pop(k) for k in ("$ref", "not") + SCHEMA_LISTS if k in schema}
    if composed:
        schema["anyOf"] = [{"type": "null"}, composed]
    return schema


def format_checker():
    checker = jsonschema.FormatChecker(formats=())
    checker.checks("date-time")(lambda value: not isinstance(value, str) or bool(RFC3339.match(value)))
    return checker


def media_matches(declared, media):
    kind, _, sub = declared.partition("/")
    have_kind, _, have_sub = media.partition("/")
    return kind in ("*", have_kind) and sub in ("*", have_sub)


class Spec:
    """api/openapi.yaml, its routes, and the validators compiled so far."""

    def __init__(self, path=SPEC_PATH):
        with open(path, encoding="utf-8") as f:
            self.doc = yaml.load(f, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        schemas = self.doc.get("components", {}).get("schemas", {})
        self.definitions = {name: to_json_schema(s) for name, s in schemas.items()}
        self.routes = []  # (regex, template, path item); literal paths before templated ones
        for template, item in self.doc["paths"].items():
            pattern = "".join("[^/]+" if part.startswith("{") else re.escape(part)
                              for part in re.split(r"(\{[^}]+\})", template))
            self.routes.append((re.compile(pattern), template, item))
        self.routes.sort(key=lambda r: "{" in r[1])
        self.formats = format_checker()
        self.validators = {}

    def resolve(self, node):
        """Follows a local $ref (#/components/responses/..., headers, ...)."""
        while isinstance(node, dict) and "$ref" in node:
            target = self.doc
            for part in node["$ref"].lstrip("#/").split("/"):
                target = target[part.replace("~1", "/").replace("~0", "~")]
            node = target
        return node

    def route(self, path):
        for regex, template, item in self.routes:
            if regex.fullmatch(path):
                return template, item
        return None, None

    def validator(self, key, schema):
        v = self.validators.get(key)
        if v is None:
            root = {"allOf": [to_json_schema(schema)], "definitions": self.definitions}
            jsonschema.Draft4Validator.check_schema(root)
            v = self.validators.setdefault(key, jsonschema.Draft4Validator(root, format_checker=self.formats))
        return v

    def operation(self, method, path, status):
        """(operation key, response object) for the answer, or a reason why none is declared."""
        template, item = self.route(path)
        op = item.get(method.lower()) if item else None
        if op is None:
            if status != 404:
                what = "no path of the spec matches" if item is None else "%s is not declared for %s" % (
                    method, template)
                return None, "%s, and the answer is not the not-found 404" % what
            # Any route the spec does not list: the server's not-found problem.
            template = "(not a route)"
            response = {"content": {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}}
            return (template, method, "404"), response
        responses = op.get("responses", {})
        for code in (str(status), "%dXX" % (status // 100), "%dxx" % (status // 100), "default"):
            if code in responses:
                return (template, method, code), self.resolve(responses[code])
        return None, "status %d is not declared for %s %s (declared: %s)" % (
            status, method, template, ", ".join(sorted(map(str, responses))))

    def check(self, method, target, status, headers, body):
        path = urllib.parse.urlsplit(target).path
        headers = {k.lower(): v for k, v in dict(headers).items()}

        def mismatch(what):
            raise OpenApiMismatch("api/openapi.yaml: %s %s answered %s: %s" % (method, target, status, what))

        key, response = self.operation(method, path, status)
        if key is None:
            mismatch(response)
        content = response.get("content") or {}
        media = headers.get("content-type", "").split(";")[0].strip().lower()
        if not content:
            if body:
                mismatch("the spec declares no body, the server sent %d bytes (%s)" % (len(body), media or "no type"))
            return
        declared = [m for m in content if media_matches(m.lower(), media)]
        if not media or not declared:
            mismatch("Content-Type %r is not one of %s" % (media, ", ".join(content)))
        if not (media == "application/json" or media.endswith("+json")):
            return
        schema = (content[declared[0]] or {}).get("schema")
        if schema is None:
            return
        try:
            doc = json.loads(body)
        except ValueError as e:
            mismatch("the %s body is not JSON (%s): %r" % (media, e, body[:200]))
        error = jsonschema.exceptions.best_match(self.validator(key + (declared[0],), schema).iter_errors(doc))
        if error is not None:
            where = "/".join(str(p) for p in error.absolute_path) or "(the body)"
            rule = "/".join(str(p) for p in error.schema_path)
            text = body[:300].decode(errors="replace")
            mismatch("%s at %s (schema %s); body: %s" % (error.message, where, rule, text))


_spec = None
_spec_lock = threading.Lock()
_count_lock = threading.Lock()
counts = {"checked": 0, "children": 0}


def spec():
    global _spec
    with _spec_lock:
        if _spec is None:
            _spec = Spec()
        return _spec


def _record(line):
    path = os.environ.get(RECORD_ENV)
    if path:
        with _count_lock, open(path, "a", encoding="utf-8") as f:
            f.write(line.replace("\n", " ") + "\n")


def check(method, target, status, headers, body):
    """Raises OpenApiMismatch unless the answer is one the spec declares."""
    try:
        spec().check(method, target, status, headers, body or b"")
    except OpenApiMismatch as e:
        _record("mismatch " + str(e))
        raise
    with _count_lock:
        counts["checked"] += 1
    _record("ok")


def check_raw(method, target, data):
    """Checks a response read off a raw socket (status line, headers, body);
    nothing when the server closed without answering."""
    if not data:
        return
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split(" ", 2)[1])
    headers = dict(line.split(":", 1) for line in lines[1:] if ":" in line)
    headers = {k.strip().lower(): v.strip() for k, v in headers.items()}
    if "content-length" in headers:
        body = body[:int(headers["content-length"])]
    check(method, target, status, headers, body)


class CheckingHandler(urllib.request.BaseHandler):
    """Checks each urllib response; runs before HTTPErrorProcessor (order
    1000) turns 4xx/5xx answers into HTTPError, so those are checked too."""

    handler_order = 400

    def http_response(self, request, response):
        body = response.read()
        response.close()
        check(request.get_method(), request.selector, response.code, response.headers, body)
        replay = urllib.response.addinfourl(io.BytesIO(body), response.headers, response.url, response.code)
        replay.msg = response.msg
        return replay

    https_response = http_response


def install():
    urllib.request.install_opener(urllib.request.build_opener(CheckingHandler))


def run_script(script, args, env=None, **kwargs):
    """subprocess.run of `python3 script args` with every response the child
    receives checked as well; fails here, naming them, on any mismatch."""
    with tempfile.NamedTemporaryFile(prefix="loopid-openapi-", suffix=".txt") as record:
        env = dict(os.environ if env is None else env, **{RECORD_ENV: record.name})
        p = subprocess.run([sys.executable, os.path.abspath(__file__), script] + list(args), env=env, **kwargs)
        with open(record.name, encoding="utf-8") as f:
            lines = f.read().splitlines()
    with _count_lock:
        counts["children"] += lines.count("ok")
    bad = [line[len("mismatch "):] for line in lines if line.startswith("mismatch ")]
    if bad:
        raise OpenApiMismatch("%s %s:\n%s" % (os.path.basename(script), " ".join(args), "\n".join(bad)))
    return p


@atexit.register
def _report():
    total = counts["checked"] + counts["children"]
    if total and not os.environ.get(RECORD_ENV):
        print("openapi_check: %d responses validated against api/openapi.yaml (%d of them in child processes)"
              % (total, counts["children"]), file=sys.stderr)


if __name__ == "__main__":
    # python3 openapi_check.py SCRIPT ARGS...: runs SCRIPT as __main__ with the check installed.
    install()
    script = sys.argv[1]
    sys.argv = sys.argv[1:]
    sys.path.insert(0, os.path.dirname(os.path.abspath(script)))
    runpy.run_path(script, run_name="__main__")
