#!/usr/bin/env python3
"""Prints the benchmark table from the files bench/run.sh wrote (standard library only).

usage: report.py OUT_DIR

OUT_DIR holds, per N in SIZES: truth_N.txt (true eigenvalues), loopid_N.json
(result of `loopid identify`), loopid_time_N.txt (/usr/bin/time -v of that run,
best of the repeats), core_N.txt (bench_core synth line), n4sid_N.txt and
arx_N.txt (bench/octave_peer.m lines); daisy_loopid.txt, daisy_octave.txt;
service.txt (bench/service_bench.py lines).

Accuracy is the largest distance between a true eigenvalue and the estimated
eigenvalue matched to it, minimised over the matchings (bottleneck
assignment). An estimate with more poles than the plant (Octave's arx:
na = 20 per output) is matched on its best 6.
"""
import json
import os
import re
import sys


def parse_kv(line):
    out = {}
    for tok in line.split():
        if "=" in tok:
            k, v = tok.split("=", 1)
            out[k] = v
    return out


def parse_eigs(text):
    eigs = []
    for pair in text.split(";"):
        if pair:
            re_, im = pair.split(",")
            eigs.append(complex(float(re_), float(im)))
    return eigs


def has_matching(dist, limit):
    """True when every row can be assigned its own column with dist <= limit."""
    ncols = len(dist[0])
    owner = [-1] * ncols

    def augment(r, seen):
        for c in range(ncols):
            if dist[r][c] <= limit and not seen[c]:
                seen[c] = True
                if owner[c] < 0 or augment(owner[c], seen):
                    owner[c] = r
                    return True
        return False

    return all(augment(r, [False] * ncols) for r in range(len(dist)))


def eig_error(true, est):
    if len(est) < len(true):
        return float("inf")
    dist = [[abs(t - e) for e in est] for t in true]
    for limit in sorted(set(d for row in dist for d in row)):
        if has_matching(dist, limit):
            return limit
    return float("inf")


def read(path):
    with open(path) as f:
        return f.read()


def time_v(path):
    """Wall seconds, user+sys CPU seconds and max RSS [MB] from /usr/bin/time -v."""
    text = read(path)
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", text).group(1)
    parts = [float(p) for p in wall.split(":")]
    secs = sum(p * 60 ** i for i, p in enumerate(reversed(parts)))
    user = float(re.search(r"User time \(seconds\): (\S+)", text).group(1))
    sys_ = float(re.search(r"System time \(seconds\): (\S+)", text).group(1))
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", text).group(1)) / 1024.0
    return secs, user + sys_, rss


def main():
    out = sys.argv[1]
    sizes = [s for s in os.environ.get("SIZES", "10000 100000 1000000").split()]
    rows = []
    core_ms = {}
    for n in sizes:
        truth = [complex(*map(float, l.split())) for l in read(os.path.join(out, "truth_%s.txt" % n)).splitlines() if l]
        wall, cpu, rss = time_v(os.path.join(out, "loopid_time_%s.txt" % n))
        nothp_path = os.path.join(out, "loopid_nothp_time_%s.txt" % n)
        nothp = time_v(nothp_path) if os.path.exists(nothp_path) else None
        era_path = os.path.join(out, "loopid_era_time_%s.txt" % n)
        era = time_v(era_path) if os.path.exists(era_path) else None
        era_json = os.path.join(out, "loopid_era_%s.json" % n)
        era_err = float("nan")
        if os.path.exists(era_json):
            modes = json.loads(read(era_json)).get("modes") or []
            era_err = eig_error(truth, [complex(*m["eigenvalue"]) for m in modes])
        diag_path = os.path.join(out, "loopid_diag_time_%s.txt" % n)
        diag = time_v(diag_path) if os.path.exists(diag_path) else None
        diag_json = os.path.join(out, "loopid_diag_%s.json" % n)
        diag_ran = None
        if os.path.exists(diag_json):
            diag_ran = json.loads(read(diag_json)).get("diagnosis") is not None
        csv_mb = os.path.getsize(os.path.join(out, "cl_%s.csv" % n)) / 1e6
        core = parse_kv(read(os.path.join(out, "core_%s.txt" % n)))
        core_ms[n] = float(core["identify_ms"])
        lo_err = eig_error(truth, parse_eigs(core["eig"]))
        peers = {}
        for tool in ("n4sid", "arx"):
            path = os.path.join(out, "%s_%s.txt" % (tool, n))
            if os.path.exists(path) and read(path).strip():
                kv = parse_kv(read(path))
                peers[tool] = (float(kv["read_s"]), float(kv["estimate_s"]), eig_error(truth, parse_eigs(kv.get("eig", ""))))
        rows.append((n, wall, cpu, rss, csv_mb, core, lo_err, peers, (nothp, era, era_err), diag, diag_ran))

    print()
    print("Closed-loop 2x2, 6-state plant, OCID p = 20 (loopid) | n4sid n = 6, s = 20 | arx na = nb = 20 (Octave %s)" %
          os.environ.get("OCTAVE_VERSION", ""))
    print("times in seconds; Octave times are read + estimate measured inside Octave (start-up excluded);")
    print("loopid whole = the `loopid identify --no-diagnose` process (start, read CSV, identify, validate, write JSON),")
    print("best of repeats; default CLI = the same without --no-diagnose, best of repeats (the diagnosis runs when the")
    print("residual tests fail; 'diag' marks that it ran), and its ratio to loopid whole;")
    print("(cpu) = its user + system CPU time; no huge pages = the same with LOOPID_HUGE_PAGES=0 and ERA only = the same")
    print("with --refine off (both best of repeats too); read+parse/identify/arx/validation/refine = bench_core (in-process, best of repeats)")
    print()
    hdr = ("N", "loopid whole", "(cpu)", "no huge pages", "ERA only", "default CLI", "default/whole", "read+parse", "identify",
           "identify ERA only", "arx",
           "validation", "refine", "oct n4sid", "oct arx", "n4sid/whole", "arx/whole", "n4sid/ERA only", "arx/ERA only",
           "eig err loopid", "ERA only", "eig err n4sid", "eig err arx", "peak MB", "csv MB")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for n, wall, cpu, rss, csv_mb, core, lo_err, peers, (nothp, era, era_err), diag, diag_ran in rows:
        n4 = peers.get("n4sid")
        ax = peers.get("arx")
        n4t = n4[0] + n4[1] if n4 else float("nan")
        axt = ax[0] + ax[1] if ax else float("nan")
        cells = [
            "%.0e" % float(n),
            "%.3f" % wall,
            "%.3f" % cpu,
            "%.3f" % nothp[0] if nothp else "-",
            "%.3f" % era[0] if era else "-",
            ("%.3f%s" % (diag[0], " diag" if diag_ran else "")) if diag else "-",
            "%.2fx" % (diag[0] / wall) if diag else "-",
            "%.3f" % ((float(core.get("read_ms", "0")) + float(core["parse_ms"])) / 1e3),
            "%.3f" % (float(core["identify_ms"]) / 1e3),
            "%.3f" % (float(core.get("identify_era_ms", "nan")) / 1e3),
            "%.3f" % (float(core["arx_ms"]) / 1e3),
            "%.3f" % (float(core.get("t_validation", "nan")) / 1e3),
            "%.3f" % (float(core.get("t_refine", "0")) / 1e3),
            "%.2f" % n4t,
            "%.2f" % axt,
            "%.1fx" % (n4t / wall),
            "%.1fx" % (axt / wall),
            "%.1fx" % (n4t / era[0]) if era else "-",
            "%.1fx" % (axt / era[0]) if era else "-",
            "%.2e" % lo_err,
            "%.2e" % era_err,
            "%.2e" % n4[2] if n4 else "-",
            "%.2e" % ax[2] if ax else "-",
            "%.0f" % rss,
            "%.0f" % csv_mb,
        ]
        print("| " + " | ".join(cells) + " |")
    big = {r[0]: r for r in rows}
    if "100000" in big and "1000000" in big:
        w5, w6 = big["100000"][1], big["1000000"][1]
        c5, c6 = float(big["100000"][5]["identify_ms"]), float(big["1000000"][5]["identify_ms"])
        a5, a6 = float(big["100000"][5]["arx_ms"]), float(big["1000000"][5]["arx_ms"])
        print()
        print("1e6/1e5 time ratio: whole process %.1f, identify %.1f, arx %.1f" % (w6 / w5, c6 / c5, a6 / a5))

    dl = os.path.join(out, "daisy_loopid.txt")
    do = os.path.join(out, "daisy_octave.txt")
    if os.path.exists(dl) and os.path.exists(do):
        lo = {l.split()[0]: l.split()[1:] for l in read(dl).splitlines() if l.strip()}
        oc = {l.split()[0]: l.split()[1:] for l in read(do).splitlines() if l.strip() and not l.startswith("error:")}
        print()
        print("DaISy validation fit [%] (book splits and orders, x0 by least squares)")
        print()
        print("| data set | loopid (OKID) | Octave n4sid | loopid >= n4sid on every output |")
        print("|---|---|---|---|")
        for name in lo:
            a = lo[name]
            b = oc.get(name, [])
            try:
                ok = len(a) == len(b) and all(float(x) >= float(y) for x, y in zip(a, b))
            except ValueError:
                ok = False
            print("| %s | %s | %s | %s |" % (name, " ".join(a), " ".join(b), "yes" if ok else "no"))

    sv = os.path.join(out, "service.txt")
    if os.path.exists(sv):
        print()
        print("Service (loopid-server over loopback)")
        print()
        for line in read(sv).splitlines():
            print("- " + line)


if __name__ == "__main__":
    main()
