#!/usr/bin/env python3
"""Writes the seed corpora fuzz/corpus/<target>/ from the examples and the
shapes the tests and docs use (docs/api.md: datasets, job spec, MODEL and
CONTROLLER JSON, the HTTP API). Each seed stays under 8 KB; the input
format of each target is described at the top of its source file.

    python3 fuzz/make_corpus.py        # rewrites fuzz/corpus/
"""
import json
import os
import shutil

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")
MAX_SEED = 8192
KEY = "fuzz-key-0123456789"           # fuzz/http_harness.hpp kApiKey
BOUNDARY = "loopid-fuzz-boundary"     # fuzz/fuzz_multipart.cpp kBoundary


def example_head(name, rows):
    with open(os.path.join(ROOT, "examples", name), encoding="utf-8") as f:
        return "".join(f.readline() for _ in range(rows + 1))


SISO = example_head("closed_loop_siso.csv", 40)
MIMO = example_head("closed_loop_mimo.csv", 20)
UNSTABLE = example_head("closed_loop_unstable.csv", 30)
SHORT = example_head("closed_loop_siso.csv", 12)  # too short for a job (its holdout), fine as a dataset


def csv_columns(text):
    lines = [line.split(",") for line in text.strip().splitlines()]
    return {name: [float(row[i]) for row in lines[1:]] for i, name in enumerate(lines[0])}


def signals_json(text):
    cols = csv_columns(text)
    t = cols.pop("t")
    return {"dt": round(t[1] - t[0], 12), "signals": cols}


FRF = ("f,G11_re,G11_im,G12_mag_db,G12_phase_deg,w\n"
       "0.5,1.0,-0.5,0,90,1\n1.0,0.8,-0.7,-20,180,2\n2.0,0.1,-0.9,20,-90,1\n")
FRF_RE_IM = "# exact FRF\nf,G11_re,G11_im\n" + "".join(
    "%g,%g,%g\n" % (0.5 * k, 1.0 / (1 + 0.1 * k), -0.05 * k) for k in range(1, 12))

MODEL4 = {"dt": 0.01,
          "A": [[0.9, 0.1, 0, 0], [-0.1, 0.9, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 0.2]],
          "B": [[0], [1], [0.5], [0.1]], "C": [[1, 0, 1, 0]], "D": [[0]]}
MODEL4_GAINS = dict(MODEL4, K=[[0.1], [0.2], [0], [0]], F=[[1, 2, 3, 4]])
MODEL1 = {"dt": 0.01, "A": 0.5, "B": 1, "C": 2}
CONTINUOUS = {"continuous": True, "dt": 0.01, "A": [[0, 1], [0, 0]], "B": [[0], [1]], "C": [[1, 0]], "order": 2}
MIMO_MODEL = {"A": [[0.5, 0], [0, 0.3]], "B": [[1, 0], [0, 1]], "C": [[1, 1]]}
OBSERVER = {"type": "observer_state_feedback", "F": [[0.1, 0.2, 0.3, 0.4]], "L": [[1], [0], [0], [0]]}
STATE_SPACE = {"type": "state_space", "dt": 0.01, "A": [[1.0]], "B": [[0.01]], "C": [[-2.0]], "D": [[-0.5]],
               "inputs": ["y1"]}
STATIC_GAIN = {"type": "state_space", "D": [[1.0, -0.5]], "inputs": ["r1", "y1"]}
PLANT_OBSERVER = {"type": "observer_state_feedback", "F": [[0.1, 0.2]], "L": [[1], [0]]}  # the 2-state fuzz plant


def dumps(value):
    return json.dumps(value, separators=(",", ":"))


def csv_seeds():
    """fuzz_csv: selector byte (parser in the low two bits), then the text."""
    crlf = SHORT.replace("\n", "\r\n")
    quoted = SHORT.replace("t,r1,u1,y1", '"t","r1","u1","y1"', 1)
    commented = "\ufeff# recorded on the rig\n# dt 0.01 s\n\n" + SHORT
    feedback = "t,r1,uf1,u1,y1\n0,1,0,1,0\n0.01,1,-0.1,0.9,0.2\n0.02,-1,-0.2,-1.2,0.3\n" \
               "0.03,-1,0.1,-0.9,-0.1\n0.04,1,0.2,1.2,-0.4\n"
    no_time = "\n".join(",".join(line.split(",")[1:]) for line in SHORT.splitlines()) + "\n"
    return {
        "siso.csv": b"\x00" + SISO.encode(),
        "mimo.csv": b"\x00" + MIMO.encode(),
        "unstable.csv": b"\x00" + UNSTABLE.encode(),
        "crlf.csv": b"\x00" + crlf.encode(),
        "quoted_header.csv": b"\x00" + quoted.encode(),
        "comments_bom.csv": b"\x00" + commented.encode(),
        "feedback_column.csv": b"\x20" + feedback.encode(),   # min_samples 1
        "column_map_no_time.csv": b"\xc0" + no_time.encode(),  # dt given, columns without a time column
        "column_map.csv": b"\x80" + SHORT.encode(),
        "signals.json": b"\x01" + dumps(signals_json(SHORT)).encode(),
        "signals_mimo.json": b"\x01" + dumps(signals_json(MIMO)).encode(),
        "signals_t0.json": b"\x01" + dumps(dict(signals_json(SHORT), t0=2.5)).encode(),
        "sniffed_json.txt": b"\x02" + dumps(signals_json(SHORT)).encode(),
        "sniffed_csv.txt": b"\x02" + SHORT.encode(),
        "outputs_only.csv": b"\x28" + "t,y1\n0,1\n0.01,2\n0.02,3\n".encode(),  # no inputs required
        "frf_mixed.csv": b"\x07" + FRF.encode(),
        "frf_re_im.csv": b"\x07" + FRF_RE_IM.encode(),
        "frf_nyquist.csv": b"\x03" + FRF.encode(),
    }


def spec_seeds():
    """fuzz_job_spec: the JSON text."""
    data = {"csv": SISO}
    specs = {
        "csv_auto.json": {"dataset": data},
        "ocid.json": {"dataset": data, "method": "ocid", "order": 2, "markov_order": 10, "refine": "off"},
        "okid_holdout.json": {"dataset": {"csv": SISO}, "method": "okid", "order": "auto",
                              "validation": {"holdout": 0.25}, "simulation": "open_loop", "timeout_s": 30},
        "validation_dataset.json": {"dataset": {"csv": SISO}, "validation": {"dataset": {"csv": SISO}}},
        "signals.json": {"dataset": signals_json(SISO), "dt": 0.01, "diagnose": True},
        "columns.json": {"dataset": {"csv": SISO}, "columns": {"time": "t", "inputs": ["u1"], "outputs": ["y1"],
                                                              "references": ["r1"]}},
        "columns_no_time.json": {"dataset": {"csv": SISO}, "columns": {"time": None}, "dt": 0.01},
        "prior_observer.json": {"dataset": {"csv": SISO},
                                "prior_model": {"model": MODEL4, "controller": OBSERVER}, "simulation": "closed_loop"},
        "prior_state_space.json": {"dataset": {"csv": SISO},
                                   "prior_model": {"model": MODEL4, "controller": STATE_SPACE}},
        "prior_bare.json": {"dataset": {"csv": SISO}, "prior_model": MODEL1},
        "recursive.json": {"dataset": data, "method": "recursive",
                           "recursive": {"observability_indices": [2], "alpha_poles": 0.5, "memory": "auto",
                                         "process_noise": 1e-4, "measurement_noise": [0.01], "model_from": "batch"}},
        "recursive_inf.json": {"dataset": data, "method": "recursive", "recursive": {"memory": "inf",
                                                                                     "model_from": "recursive"}},
        "frequency.json": {"dataset": data, "method": "frequency",
                           "frequency": {"degree": 2, "form": "lmfd", "segment_length": 16, "overlap": 0.5,
                                         "use_reference": True, "refit": True}},
        "frequency_frf.json": {"dataset": {"csv": FRF}, "method": "frequency", "dt": 0.1,
                               "frequency": {"degree": "auto", "form": "auto"}},
        "dataset_id.json": {"dataset": {"id": "ds_0123456789abcdef0123456789abcdef"}},
        "mimo.json": {"dataset": {"csv": MIMO}, "method": "auto", "order": 4},
        # from tests/service/test_bad_input.py
        "bad_unknown_field.json": {"dataset": data, "bogus_field": 1},
        "bad_missing_dataset.json": {"method": "ocid"},
        "bad_method.json": {"dataset": data, "method": "magic"},
        "bad_order.json": {"dataset": data, "order": -3},
        "bad_holdout.json": {"dataset": data, "validation": {"holdout": 1.5}},
        "bad_timeout.json": {"dataset": data, "timeout_s": -1},
        "bad_prior.json": {"dataset": data, "prior_model": {"A": "x"}},
    }
    seeds = {name: dumps(spec).encode() for name, spec in specs.items()}
    seeds["bad_syntax.json"] = b'{"dataset": {"csv": "t,u1'
    seeds["bad_not_object.json"] = b"[1, 2, 3]"
    return seeds


def model_seeds():
    """fuzz_model_json: selector byte (parser in the low two bits; 4 = the
    two-input data), then the JSON text."""
    seeds = {
        "model4.json": (0, MODEL4), "model4_gains.json": (0, MODEL4_GAINS), "model1.json": (0, MODEL1),
        "continuous.json": (0, CONTINUOUS), "default_dt.json": (1, {k: v for k, v in MODEL4.items() if k != "dt"}),
        "prior_bare.json": (2, MODEL4),
        "prior_observer.json": (2, {"model": MODEL4, "controller": OBSERVER}),
        "prior_state_space.json": (2, {"model": MODEL4, "controller": STATE_SPACE}),
        "prior_static_gain.json": (2, {"model": MODEL4, "controller": STATIC_GAIN}),
        "prior_mimo.json": (6, {"model": dict(MIMO_MODEL, dt=0.01)}),
        "controller_observer.json": (3, PLANT_OBSERVER),
        "controller_state_space.json": (3, STATE_SPACE),
        "controller_static_gain.json": (3, STATIC_GAIN),
        "controller_mimo.json": (7, {"type": "state_space", "A": [[0.5]], "B": [[1]], "C": [[1], [0]],
                                     "inputs": ["y1"]}),
        "bad_rows.json": (0, dict(MODEL4, B=[[0], [1], [0.5]])),
        "bad_entry.json": (0, dict(MODEL4, B=[[0], ["x"], [0], [0]])),
    }
    return {name: bytes([sel]) + dumps(value).encode() for name, (sel, value) in seeds.items()}


def request(method, target, body=b"", headers=(), auth=True, length=True):
    lines = ["%s %s HTTP/1.1" % (method, target), "Host: loopid"]
    if auth:
        lines.append("Authorization: Bearer " + KEY)
    lines += list(headers)
    if length and (body or method == "POST"):
        lines.append("Content-Length: %d" % len(body))
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


def multipart_body(parts):
    chunks = []
    for name, filename, ctype, content in parts:
        chunks.append(("--%s\r\nContent-Disposition: form-data; name=\"%s\"; filename=\"%s\"\r\n"
                       "Content-Type: %s\r\n\r\n" % (BOUNDARY, name, filename, ctype)).encode())
        chunks.append(content.encode())
        chunks.append(b"\r\n")
    chunks.append(("--%s--\r\n" % BOUNDARY).encode())
    return b"".join(chunks)


def multipart_seeds():
    """fuzz_multipart: the body; a first line starting with '?' is the query."""
    data = ("data", "run.csv", "text/csv", SISO)
    spec = ("spec", "spec.json", "application/json", dumps({"method": "ocid", "order": 2}))
    full_spec = ("spec", "spec.json", "application/json", dumps({"dataset": {"csv": SISO}}))
    validation = ("validation", "val.csv", "text/csv", SISO)
    prior = ("prior", "prior.json", "application/json", dumps({"model": MODEL4, "controller": OBSERVER}))
    return {
        "data.txt": multipart_body([data]),
        "data_query.txt": b"?method=okid&order=2&holdout=0.25&inputs=u1&outputs=y1\n" + multipart_body([data]),
        "data_spec.txt": multipart_body([data, spec]),
        "all_parts.txt": multipart_body([data, spec, validation, prior]),
        "spec_only.txt": multipart_body([full_spec]),
        "repeated_part.txt": multipart_body([data, data]),
        "unknown_part.txt": multipart_body([data, ("extra", "x.txt", "text/plain", "x")]),
        "no_dataset.txt": multipart_body([spec]),
        "conflict.txt": b"?method=ocid\n" + multipart_body([data, spec]),
        "empty.txt": ("--%s--\r\n" % BOUNDARY).encode(),
    }


def http_seeds():
    """fuzz_http: raw bytes on one connection."""
    spec = dumps({"dataset": {"csv": SISO}, "method": "ocid"}).encode()
    jtype = "Content-Type: application/json"
    job = "/v1/jobs/job_0123456789abcdef0123456789abcdef"
    mp = multipart_body([("data", "run.csv", "text/csv", SISO)])
    return {
        "livez.http": request("GET", "/livez", auth=False),
        "readyz.http": request("GET", "/readyz", auth=False),
        "metrics.http": request("GET", "/metrics", auth=False),
        "openapi.http": request("GET", "/v1/openapi.yaml"),
        "list_jobs.http": request("GET", "/v1/jobs?status=queued&page_size=2"),
        "list_page_token.http": request("GET", "/v1/jobs?page_token=djE6MTA"),
        "get_job_wait.http": request("GET", job + "?wait=0.5"),
        "get_result.http": request("GET", job + "/result"),
        "get_report.http": request("GET", job + "/report"),
        "delete_job.http": request("DELETE", job),
        "get_dataset.http": request("GET", "/v1/datasets/ds_0123456789abcdef0123456789abcdef"),
        "post_job_json.http": request("POST", "/v1/jobs", spec, [jtype, "X-Request-Id: fuzz-1"]),
        "post_job_idempotent.http": request("POST", "/v1/jobs", spec, [jtype, "Idempotency-Key: k-1"]),
        "post_job_csv.http": request("POST", "/v1/jobs?method=okid&order=2&dt=0.01", SISO.encode(),
                                     ["Content-Type: text/csv"]),
        "post_job_multipart.http": request("POST", "/v1/jobs", mp,
                                           ["Content-Type: multipart/form-data; boundary=" + BOUNDARY]),
        "post_dataset_csv.http": request("POST", "/v1/datasets", SISO.encode(), ["Content-Type: text/csv"]),
        "post_dataset_json.http": request("POST", "/v1/datasets", dumps(signals_json(SISO)).encode(), [jtype]),
        "expect_continue.http": request("POST", "/v1/jobs", spec, [jtype, "Expect: 100-continue"]),
        "chunked.http": request("POST", "/v1/jobs", b"5\r\n{\"a\":\r\n0\r\n\r\n",
                                [jtype, "Transfer-Encoding: chunked"], length=False),
        "bad_length.http": request("POST", "/v1/jobs", b"{}", [jtype, "Content-Length: 1x"], length=False),
        "too_large.http": request("POST", "/v1/jobs", b"{}", [jtype, "Content-Length: 999999999999"], length=False),
        "no_auth.http": request("POST", "/v1/jobs", spec, [jtype], auth=False),
        "form_urlencoded.http": request("POST", "/v1/jobs", b"a=1&b=2",
                                        ["Content-Type: application/x-www-form-urlencoded"]),
        "no_content_type.http": request("POST", "/v1/jobs", SISO.encode()),
        "pipelined.http": request("GET", "/v1/jobs") + request("POST", "/v1/jobs", b"[1]", [jtype]) +
                          request("GET", "/readyz", auth=False),
        "unknown_route.http": request("PUT", "/v1/things/1", b"x"),
        "repeated_query.http": request("GET", "/v1/jobs?status=queued&status=failed"),
    }


def main():
    targets = {"fuzz_csv": csv_seeds(), "fuzz_job_spec": spec_seeds(), "fuzz_model_json": model_seeds(),
               "fuzz_http": http_seeds(), "fuzz_multipart": multipart_seeds()}
    for target, seeds in targets.items():
        folder = os.path.join(CORPUS, target)
        shutil.rmtree(folder, ignore_errors=True)
        os.makedirs(folder)
        for name, content in seeds.items():
            if len(content) >= MAX_SEED:
                raise SystemExit("%s/%s: %d bytes, seeds stay under %d" % (target, name, len(content), MAX_SEED))
            with open(os.path.join(folder, name), "wb") as f:
                f.write(content)
        print("%-16s %3d seeds, %6d bytes" % (target, len(seeds), sum(len(c) for c in seeds.values())))


if __name__ == "__main__":
    main()
