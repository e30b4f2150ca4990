#!/usr/bin/env python3
"""Merges the case lines of sharded runs of the diagnosis long mode
(loopid_tests "[broad-long]" under LOOPID_SHARD=i/n, one output file per
shard) into one table: per cause and per plant kind the cases right where
findable and of all, the confusion matrix, and the clean records' false
alarms.

    python3 scripts/diagnosis_table.py long_0.txt long_1.txt

A case line reads "case CAUSE | KIND | seed S | top TOP FLAGS [(not findable)] | ...",
FLAGS being C (cause), P (parameters), G (gain), F (fit) or '-'; right = C, P and G.
A clean line reads "clean | KIND | seed S | top TOP"."""
import collections
import re
import sys

CASE = re.compile(r"^case (\S+) \| (.+?) \| seed (\d+) \| top (\S*) ([C-][P-][G-][F-])( \(not findable\))?")
CLEAN = re.compile(r"^clean \| (.+?) \| seed (\d+) \| top (\S*)")


def main(paths):
    per_cause = collections.defaultdict(lambda: [0, 0, 0, 0])  # cases, findable, right, right & findable
    per_kind = collections.defaultdict(lambda: [0, 0, 0, 0])
    confusion = collections.defaultdict(collections.Counter)
    clean = collections.Counter()
    clean_alarms = collections.Counter()
    seeds = set()
    for path in paths:
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                m = CASE.match(line)
                if m:
                    cause, kind, seed, top, flags, not_findable = m.groups()
                    seeds.add(int(seed))
                    right = flags[:3] == "CPG"
                    findable = not_findable is None
                    for t in (per_cause[cause], per_kind[kind]):
                        t[0] += 1
                        t[1] += findable
                        t[2] += right
                        t[3] += right and findable
                    confusion[cause][top or "?"] += 1
                    continue
                m = CLEAN.match(line)
                if m:
                    kind, _, top = m.groups()
                    clean[kind] += 1
                    clean_alarms[kind] += top != "none"
                    confusion["none"][top or "?"] += 1

    def pct(k, n):
        return "%d/%d (%.1f %%)" % (k, n, 100.0 * k / n if n else 0.0)

    print("seeds %s, %d effect cases, %d clean records" % (
        "%d-%d" % (min(seeds), max(seeds)) if seeds else "-", sum(t[0] for t in per_cause.values()), sum(clean.values())))
    print("\n| cause | right where findable | right of all |")
    print("|---|---|---|")
    tot = [0, 0, 0, 0]
    for cause in sorted(per_cause):
        t = per_cause[cause]
        tot = [a + b for a, b in zip(tot, t)]
        print("| %s | %s | %s |" % (cause, pct(t[3], t[1]), pct(t[2], t[0])))
    print("| **all** | %s | %s |" % (pct(tot[3], tot[1]), pct(tot[2], tot[0])))
    print("\n| plant kind | right where findable | right of all | clean false alarms |")
    print("|---|---|---|---|")
    for kind in sorted(per_kind):
        t = per_kind[kind]
        print("| %s | %s | %s | %s |" % (kind, pct(t[3], t[1]), pct(t[2], t[0]), pct(clean_alarms[kind], clean[kind])))
    print("\nclean records: %s false alarms" % pct(sum(clean_alarms.values()), sum(clean.values())))
    print("\nconfusion (hidden cause: top findings):")
    for cause in sorted(confusion):
        print("  %s: %s" % (cause, ", ".join("%s %d" % kv for kv in confusion[cause].most_common())))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: diagnosis_table.py SHARD_OUTPUT...")
    main(sys.argv[1:])
