#!/usr/bin/env python3
"""The layering of docs/architecture.md, checked on the sources:

- core/ includes only Eigen and the C++ standard library (no JSON, HTTP,
  logging or database header), and its packages depend one way:
  model <- okid <- methods, diagnosis <- {model, okid};
- api/ does not include server/ or tools/, core/ does not include api/;
- no file of the repository refers to a folder beside the clone (the parent
  folder's `shared` tree, or a path that climbs three folders up).

Exit 1 with every violation listed.
"""
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ALLOWED = {
    "model": {"model"},
    "okid": {"model", "okid"},
    "methods": {"model", "okid", "methods"},
    "diagnosis": {"model", "okid", "diagnosis"},
}
FOREIGN = re.compile(r"^(nlohmann|httplib|spdlog|sqlite3|libpq|postgresql|catch2|fmt)\b")
INCLUDE = re.compile(r'^\s*#\s*include\s*([<"])([^>"]+)[>"]')


def sources(folder):
    for dirpath, _, files in os.walk(os.path.join(ROOT, folder)):
        for f in sorted(files):
            if f.endswith((".hpp", ".cpp", ".h")):
                yield os.path.join(dirpath, f)


def main():
    problems, checked = [], 0
    for path in sources("core"):
        rel = os.path.relpath(path, ROOT)
        package = rel.split(os.sep)[1]
        if package not in ALLOWED:
            problems.append(f"{rel}: not in one of the packages {sorted(ALLOWED)}")
            continue
        for n, line in enumerate(open(path, encoding="utf-8"), 1):
            m = INCLUDE.match(line)
            if not m:
                continue
            checked += 1
            kind, name = m.groups()
            if kind == "<" and FOREIGN.match(name):
                problems.append(f"{rel}:{n}: core includes <{name}> (Eigen and the standard library only)")
            if kind == '"':
                parts = name.split("/")
                if parts[0] != "core" or len(parts) < 3:
                    problems.append(f'{rel}:{n}: core includes "{name}" from outside core/')
                elif parts[1] not in ALLOWED[package]:
                    problems.append(f'{rel}:{n}: package {package} includes "{name}" '
                                    f"(allowed: {sorted(ALLOWED[package])})")
    for path in sources("api"):
        rel = os.path.relpath(path, ROOT)
        for n, line in enumerate(open(path, encoding="utf-8"), 1):
            m = INCLUDE.match(line)
            if m and m.group(1) == '"' and m.group(2).startswith(("server/", "tools/")):
                problems.append(f'{rel}:{n}: api includes "{m.group(2)}"')
            checked += 1 if m else 0
    tracked = subprocess.run(["git", "-C", ROOT, "ls-files"], capture_output=True, text=True).stdout.split()
    if not tracked:  # not a git checkout: every file below the root
        tracked = [os.path.relpath(os.path.join(d, f), ROOT) for d, _, fs in os.walk(ROOT) for f in fs
                   if "/.git/" not in d]
    # The needle is assembled so that this file does not itself name the path.
    beside = re.escape("..") + "/" + "shared"
    outside = re.compile(beside + r"\b|'\.\.', '\.\.', '\.\.'")
    for rel in tracked:
        if rel.startswith("data/"):
            continue
        path = os.path.join(ROOT, rel)
        try:
            text = open(path, encoding="utf-8").read()
        except (UnicodeDecodeError, OSError):
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if outside.search(line):
                problems.append(f"{rel}:{n}: refers to a path outside the repository")
    for p in problems:
        print("VIOLATION", p)
    print(f"{checked} includes checked, {len(tracked)} files scanned: "
          f"{'ok' if not problems else str(len(problems)) + ' violations'}")
    if checked < 100:
        print("too few includes found: the scan is broken")
        return 1
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
