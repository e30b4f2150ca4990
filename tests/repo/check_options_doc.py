#!/usr/bin/env python3
"""docs/options.md lists every field of every `*Options` struct in core/ with
the default its header initialises it to, and nothing else.

    python3 tests/repo/check_options_doc.py [--write-skeleton]

Reads each header under core/, finds `struct NameOptions { ... };`, takes its
data members (type, name, initializer; a member without one is `{}`), and
compares them with the tables of docs/options.md: one section per struct,
`## NameOptions (core/path.hpp)`, rows `| `field` | `default` | meaning |`.
A field missing from the docs, a documented field the code no longer has,
or a default that differs fails the check (exit 1) with every mismatch
listed. `--write-skeleton` prints the tables from the headers (defaults and
the headers' comments) to start the document from.
"""
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def strip_comments(text):
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return text


def option_structs():
    """{struct: (header, [(field, default, comment)])} from core/**/*.hpp."""
    found = {}
    for dirpath, _, files in os.walk(os.path.join(ROOT, "core")):
        for f in sorted(files):
            if not f.endswith(".hpp"):
                continue
            path = os.path.join(dirpath, f)
            rel = os.path.relpath(path, ROOT)
            lines = strip_comments(open(path, encoding="utf-8").read()).splitlines()
            i = 0
            while i < len(lines):
                m = re.match(r"^\s*struct\s+(\w+Options)\s*\{", lines[i])
                if not m:
                    i += 1
                    continue
                name, depth, members, pending, doc = m.group(1), 1, [], "", []
                i += 1
                while i < len(lines) and depth > 0:
                    raw = lines[i]
                    i += 1
                    code, _, trailing = raw.partition("//")
                    if depth == 1 and raw.strip().startswith("///"):
                        doc.append(raw.strip()[3:].strip())
                        continue
                    opened, closed = code.count("{"), code.count("}")
                    if depth == 1 and code.strip().startswith("}"):
                        break  # the end of the struct
                    if depth == 1 and code.strip():
                        pending += " " + code.strip()
                        if pending.rstrip().endswith(";"):
                            decl = pending.strip().rstrip(";").strip()
                            pending = ""
                            comment = " ".join(doc + ([trailing.lstrip("/<").strip()] if trailing else []))
                            doc = []
                            head, eq, init = decl.partition("=")
                            if "(" in head or decl.startswith(("using ", "enum ", "struct ", "static ", "friend ")):
                                pass  # a function, type or constant, not a field
                            else:
                                field = head.split()[-1]
                                members.append((field, " ".join(init.split()) if eq else "{}", comment))
                    elif not code.strip():
                        doc = [] if not raw.strip() else doc
                    depth += opened - closed
                    if depth > 1:
                        pending = ""  # inside an inline function body
                found[name] = (rel, members)
    return found


def documented():
    """{struct: {field: default}} from docs/options.md."""
    path = os.path.join(ROOT, "docs", "options.md")
    out, current = {}, None
    for line in open(path, encoding="utf-8"):
        h = re.match(r"^##\s+(\w+Options)\b", line)
        if h:
            current = h.group(1)
            out.setdefault(current, {})
            continue
        r = re.match(r"^\|\s*`([^`]+)`\s*\|\s*`([^`]*)`\s*\|", line)
        if r and current:
            out[current][r.group(1)] = " ".join(r.group(2).split())
    return out


def main():
    code = option_structs()
    if "--write-skeleton" in sys.argv:
        for name in sorted(code):
            rel, members = code[name]
            print(f"## {name} ({rel})\n\n| field | default | meaning |\n|---|---|---|")
            for field, init, comment in members:
                print(f"| `{field}` | `{init}` | {comment} |")
            print()
        return 0
    docs = documented()
    problems = []
    for name, (rel, members) in sorted(code.items()):
        if name not in docs:
            problems.append(f"{name} ({rel}) has no section in docs/options.md")
            continue
        fields = dict((f, d) for f, d, _ in members)
        for field, init in fields.items():
            if field not in docs[name]:
                problems.append(f"{name}::{field} (default {init}) is not documented")
            elif docs[name][field] != init:
                problems.append(f"{name}::{field}: the docs say `{docs[name][field]}`, {rel} says `{init}`")
        for field in docs[name]:
            if field not in fields:
                problems.append(f"{name}::{field} is documented but {rel} has no such field")
    for name in docs:
        if name not in code:
            problems.append(f"docs/options.md documents {name}, which no header in core/ defines")
    checked = sum(len(m) for _, m in code.values())
    for p in problems:
        print("MISMATCH", p)
    print(f"{len(code)} options structs, {checked} fields checked against docs/options.md: "
          f"{'ok' if not problems else str(len(problems)) + ' mismatches'}")
    if len(code) < 5 or checked < 30:
        print("too few options found: the header parser is broken")
        return 1
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
