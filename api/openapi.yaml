openapi: 3.0.3
info:
  title: loopid
  version: 1.0.0
  # The repository carries no LICENSE file and names no licence: none is granted.
  license:
    name: UNLICENSED (no licence granted)
    url: https://choosealicense.com/no-permission/
  description: |
    Identification of linear state-space models of plants under feedback
    control (OKID / OCID + ERA), from data that test rigs upload.

    Jobs are asynchronous: `POST /v1/jobs` answers `202` with a `Location`;
    `GET` it (optionally with `?wait=S`, long polling up to 60 s) until
    `status` is `succeeded`, `failed` or `cancelled`.

    Errors are RFC 9457 problem documents (`application/problem+json`) with
    `errors[]` naming the field, CSV line and column where that helps.
    Every response carries `X-Request-Id` (echoed when the client sent a
    plain one of at most 128 characters, generated otherwise); the same id
    appears in every server log line of the request and of the job it made.

    With `--api-keys FILE` every `/v1` request and `/metrics` need
    `Authorization: Bearer KEY`, and a key sees only its own jobs and
    datasets (others answer 404). A path or method not listed here answers
    `404` `not-found` (under `/v1` after the API key check).

    Limits: bodies over `--max-upload-mb` get `413` (checked against
    `Content-Length` before the body is read, also for `Expect:
    100-continue`, and while a `gzip` or `deflate` `Content-Encoding` is
    inflated); uploads without `Content-Length` (chunked) get `411`, both
    `Content-Length` and `Transfer-Encoding` `400`, another
    `Content-Encoding` `415`. These checks run before routing, on every
    request that carries such headers. Headers or a body not received
    within the read timeout get `408` and the connection is closed; a
    client over its connection cap gets `503` `too-many-connections`.
    A full queue answers `503`, a key over its share of queued and running
    jobs `429`, a store that cannot be written (disk full) or read `503`
    `store-unavailable`, all with `Retry-After` (seconds).
servers:
  - url: http://127.0.0.1:8080
security:
  - {}
  - bearer: []
paths:
  /v1/jobs:
    post:
      operationId: createJob
      summary: Submit an identification job
      description: |
        Three forms of body:
        * `application/json`: a job spec.
        * `text/csv`: the dataset itself; the spec's scalar fields as query
          parameters (`method`, `order`, `markov_order`, `degree`, `refine`, `dt`, `holdout`,
          `simulation`, `diagnose`, `timeout_s`, and column roles `time`,
          `inputs`, `outputs`, `references`, `feedback` as comma lists), so a
          rig can `curl --data-binary @run.csv -H 'Content-Type: text/csv'`.
        * `multipart/form-data`: parts `data` (CSV), optional `spec` (JSON
          object with further fields), `validation` (CSV), `prior` (JSON
          model); query parameters as for CSV. A field given twice is 400.

        The spec is validated completely before anything is stored; a
        rejected submission leaves nothing behind. Server resource limits
        (`--max-samples`, `--max-channels`, `--max-job-timeout`, `--max-regressors` =
        markov_order × (inputs + outputs)) answer 422 `limit-exceeded`.

        `Idempotency-Key` (1 to 255 printable characters, per API key): a
        repeat with the same key and the same spec answers `200` with the
        original job (and `Idempotent-Replayed: true`); the same key with a
        different spec answers `422`. Specs are compared after parsing, so
        the same CSV with the same parameters matches whichever form sent it.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
        - $ref: '#/components/parameters/RequestId'
        - {name: method, in: query, schema: {type: string, enum: [auto, ocid, okid, frequency, recursive]}}
        - {name: order, in: query, schema: {type: string}, description: '"auto" or an integer'}
        - {name: markov_order, in: query, schema: {type: string}, description: '"auto" or an integer: the ARX order p; with method frequency the older spelling of degree'}
        - {name: degree, in: query, schema: {type: string}, description: 'method frequency: "auto" or an integer >= 1, sets frequency.degree (the matrix-fraction degree p)'}
        - {name: refine, in: query, schema: {type: string, enum: [auto, "on", "off"]}}
        - {name: dt, in: query, schema: {type: number}}
        - {name: holdout, in: query, schema: {type: number}}
        - {name: simulation, in: query, schema: {type: string, enum: [auto, open_loop, closed_loop]}}
        - {name: diagnose, in: query, schema: {type: boolean}}
        - {name: timeout_s, in: query, schema: {type: number}}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/JobSpec'}
          text/csv:
            schema: {type: string}
          application/csv:
            schema: {type: string}
          multipart/form-data:
            schema:
              type: object
              properties:
                data: {type: string, format: binary}
                spec: {type: string, format: binary}
                validation: {type: string, format: binary}
                prior: {type: string, format: binary}
      responses:
        '202':
          description: Accepted and queued.
          headers:
            Location: {schema: {type: string}, description: '/v1/jobs/{id}'}
            X-Request-Id: {$ref: '#/components/headers/RequestId'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/JobStatus'}
        '200':
          description: Idempotent replay of an earlier submission with the same key and spec.
          headers:
            Location: {schema: {type: string}}
            Idempotent-Replayed: {schema: {type: string, enum: ['true']}}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/JobStatus'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '409':
          description: '`conflict`: a concurrent request with the same `Idempotency-Key` is in progress; retry.'
          content:
            application/problem+json:
              schema: {$ref: '#/components/schemas/Problem'}
        '411': {$ref: '#/components/responses/LengthRequired'}
        '413': {$ref: '#/components/responses/TooLarge'}
        '415': {$ref: '#/components/responses/UnsupportedMediaType'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyJobs'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/SubmitUnavailable'}
    get:
      operationId: listJobs
      summary: List own jobs, newest first
      description: Items are job statuses without `result` (always null here; fetch a job for it).
      parameters:
        - {name: status, in: query, schema: {$ref: '#/components/schemas/State'}}
        - {name: page_size, in: query, schema: {type: integer, minimum: 1, maximum: 200, default: 50}}
        - {name: page_token, in: query, schema: {type: string}, description: 'opaque, from next_page_token'}
      responses:
        '200':
          description: One page.
          content:
            application/json:
              schema:
                type: object
                required: [jobs, next_page_token]
                properties:
                  jobs: {type: array, items: {$ref: '#/components/schemas/JobStatus'}}
                  next_page_token: {type: string, nullable: true}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/jobs/{id}:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      operationId: getJob
      summary: Job status (with the result once succeeded)
      parameters:
        - name: wait
          in: query
          description: |
            Block up to this many seconds (at most 60) until the job ends.
            When too many long polls are open at once, the answer comes
            without waiting and carries `Retry-After` (seconds to pause
            before polling again).
          schema: {type: number, minimum: 0, maximum: 60}
      responses:
        '200':
          description: The job.
          headers:
            Retry-After: {schema: {type: integer}, description: 'set when a long poll was answered without waiting'}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/JobStatus'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
    delete:
      operationId: cancelJob
      summary: Cancel a job
      description: |
        A queued job ends `cancelled` at once; a running job stops at its
        next cancellation checkpoint (a job that completes before reaching
        one keeps its result). Cancelling a cancelled job is a no-op (202);
        a job that already succeeded or failed answers 409.
      responses:
        '202':
          description: Cancellation accepted; the body is the job as it is now.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/JobStatus'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '409':
          description: '`already-finished`: the job succeeded or failed; there is nothing to cancel.'
          content:
            application/problem+json:
              schema: {$ref: '#/components/schemas/Problem'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/jobs/{id}/result:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      operationId: getJobResult
      summary: The result alone
      responses:
        '200':
          description: The result JSON (docs/api.md "Result").
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Result'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '409':
          description: |
            `no-result`: the job is queued or running (with Retry-After), or
            ended failed/cancelled (`job_error` is then its error).
          headers:
            Retry-After: {schema: {type: integer}, description: 'set while the job is queued or running'}
          content:
            application/problem+json:
              schema: {$ref: '#/components/schemas/NoResultProblem'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/jobs/{id}/report:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      operationId: getJobReport
      summary: The engineer's report (HTML)
      description: |
        One self-contained page (no script, no external asset; docs/report.md):
        the validation data against the prior's, the identified and the
        extended model's simulations, the diagnosis with its evidence plots,
        the Hankel singular values, the residual tests, poles and zeros,
        Bode plots, the recursive parameter trajectory, the model. For a
        failed job, why it stopped; for a running one, its progress.
      responses:
        '200':
          description: HTML page, served with a script-free Content-Security-Policy.
          content:
            text/html: {schema: {type: string}}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/jobs/{id}/model:
    parameters:
      - $ref: '#/components/parameters/JobId'
    get:
      operationId: getJobModel
      summary: The identified model alone
      description: |
        `result.model` in the model JSON format that `prior_model` and
        `loopid simulate` accept.
      responses:
        '200':
          description: The model.
          content:
            application/json:
              schema: {type: object}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '409':
          description: '`no-result`: the job has not succeeded.'
          content:
            application/problem+json:
              schema: {$ref: '#/components/schemas/Problem'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/datasets:
    post:
      operationId: createDataset
      summary: Store a dataset for reuse
      description: |
        CSV (`text/csv`) or JSON (`application/json`, `{"dt": .., "signals":
        {..}}`), validated like a job's dataset. Content addressed: the same
        bytes from the same key give the same id (201 each time). Refer to
        it in a job spec as `{"dataset": {"id": "ds_..."}}`.
      requestBody:
        required: true
        content:
          text/csv: {schema: {type: string}}
          application/csv: {schema: {type: string}}
          application/json: {schema: {type: object}}
      responses:
        '201':
          description: Stored.
          headers:
            Location: {schema: {type: string}}
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Dataset'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '411': {$ref: '#/components/responses/LengthRequired'}
        '413': {$ref: '#/components/responses/TooLarge'}
        '415': {$ref: '#/components/responses/UnsupportedMediaType'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/datasets/{id}:
    parameters:
      - {name: id, in: path, required: true, schema: {type: string, pattern: '^ds_[0-9a-f]{32}$'}}
    get:
      operationId: getDataset
      summary: Dataset metadata
      responses:
        '200':
          description: Metadata.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Dataset'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '404': {$ref: '#/components/responses/NotFound'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
  /v1/openapi.yaml:
    get:
      operationId: getOpenApi
      summary: This document
      responses:
        '200':
          description: OpenAPI 3 YAML.
          content:
            application/yaml: {schema: {type: string}}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '503': {$ref: '#/components/responses/TooManyConnections'}
  /livez:
    get:
      operationId: getLiveness
      summary: The process is alive
      security: [{}]
      responses:
        '200':
          description: Alive.
          content:
            application/json:
              schema: {type: object, required: [status], properties: {status: {type: string, enum: [alive]}}}
        '400': {$ref: '#/components/responses/BadRequest'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '503': {$ref: '#/components/responses/TooManyConnections'}
  /readyz:
    get:
      operationId: getReadiness
      summary: Ready to serve (store reachable, not draining)
      security: [{}]
      responses:
        '200':
          description: Ready.
          content:
            application/json:
              schema: {type: object, required: [status], properties: {status: {type: string, enum: [ready]}}}
        '400': {$ref: '#/components/responses/BadRequest'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '503':
          description: |
            Not ready: `draining` (shutting down), `store-unavailable` (the
            store does not answer, or its last write failed), or
            `too-many-connections`.
          headers:
            Retry-After: {schema: {type: integer}}
          content:
            application/problem+json:
              schema: {$ref: '#/components/schemas/Problem'}
  /metrics:
    get:
      operationId: getMetrics
      summary: Prometheus metrics
      description: |
        `loopid_http_requests_total{route,method,code}`,
        `loopid_http_request_duration_seconds{route,method}` (histogram),
        `loopid_jobs{state}`, `loopid_job_duration_seconds{outcome}`
        (histogram), `loopid_queue_wait_seconds` (histogram),
        `loopid_jobs_rescued_total`, `loopid_queue_capacity`,
        `loopid_workers{state}`.

        With `--api-keys` it needs a key like the `/v1` routes (`401`
        without a valid one).
      responses:
        '200':
          description: Text exposition format 0.0.4.
          content:
            text/plain: {schema: {type: string}}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '408': {$ref: '#/components/responses/RequestTimeout'}
        '500': {$ref: '#/components/responses/Internal'}
        '503': {$ref: '#/components/responses/StoreUnavailable'}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  headers:
    RequestId:
      description: Echoed or generated request id.
      schema: {type: string}
  parameters:
    JobId:
      name: id
      in: path
      required: true
      schema: {type: string, pattern: '^job_[0-9a-f]{32}$'}
    IdempotencyKey:
      name: Idempotency-Key
      in: header
      schema: {type: string, minLength: 1, maxLength: 255}
    RequestId:
      name: X-Request-Id
      in: header
      schema: {type: string, maxLength: 128}
  responses:
    BadRequest:
      description: |
        `invalid-input` (body, spec, dataset, model, multipart parts),
        `invalid-query` (unknown, repeated or bad query parameters) or
        `invalid-request` (bad or repeated `Content-Length`, `Content-Length`
        together with `Transfer-Encoding`, a body on a method that takes none,
        a body that ends early or does not decode, bad `Idempotency-Key`; the
        connection is closed after framing errors) or `http-400` (the request
        could not be parsed as HTTP).
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Unauthorized:
      description: '`unauthorized`: no API key, or not a valid one.'
      headers:
        WWW-Authenticate: {schema: {type: string}, description: 'Bearer realm="loopid"'}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    NotFound:
      description: '`not-found`: no such job or dataset, or one of another API key.'
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    RequestTimeout:
      description: |
        `request-timeout`: the headers or the body did not arrive within the
        read timeout; the connection is closed.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    LengthRequired:
      description: '`length-required`: an upload without `Content-Length` (chunked, or no length at all).'
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    TooLarge:
      description: |
        `too-large`: `Content-Length` over `--max-upload-mb`, or a `gzip` /
        `deflate` body that inflates past it.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    UnsupportedMediaType:
      description: '`unsupported-media-type`: a missing or unaccepted `Content-Type`, or a `Content-Encoding` other than `gzip` and `deflate`.'
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Unprocessable:
      description: |
        `limit-exceeded`: a server limit (samples, signals, regressors,
        `timeout_s`, states or signals of a `prior_model` or controller),
        the field named in `errors`; `unprocessable`: impossible as asked;
        `idempotency-key-reused`: the key was used with another spec.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    TooManyJobs:
      description: '`too-many-jobs`: the API key is over its share of queued and running jobs.'
      headers:
        Retry-After: {schema: {type: integer}, description: seconds}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Internal:
      description: '`internal`: the detail quotes the request id.'
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    TooManyConnections:
      description: '`too-many-connections`: the client is over its connection cap.'
      headers:
        Retry-After: {schema: {type: integer}, description: seconds}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    StoreUnavailable:
      description: |
        `store-unavailable`: the store cannot be read or written (e.g. the
        disk is full), with `Retry-After`; or `too-many-connections`.
      headers:
        Retry-After: {schema: {type: integer}, description: seconds}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    SubmitUnavailable:
      description: |
        `busy` (the queue is full), `draining` (shutting down),
        `store-unavailable` (the store cannot write, e.g. the disk is full),
        all with `Retry-After`; or `too-many-connections`.
      headers:
        Retry-After: {schema: {type: integer}, description: seconds}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
  schemas:
    State:
      type: string
      enum: [queued, running, succeeded, failed, cancelled]
    Problem:
      type: object
      required: [type, title, status, detail]
      properties:
        type: {type: string, description: 'urn:loopid:problem:<kind>'}
        title: {type: string}
        status: {type: integer}
        detail: {type: string}
        errors:
          type: array
          items:
            type: object
            properties:
              field: {type: string}
              line: {type: integer}
              column: {type: integer}
              message: {type: string}
        core_status: {type: string, description: 'identification-failed: the core status (not_enough_data, no_excitation, rank_deficient, ...)'}
    NoResultProblem:
      allOf:
        - {$ref: '#/components/schemas/Problem'}
        - type: object
          required: [job_status]
          properties:
            job_status: {$ref: '#/components/schemas/State'}
            job_error:
              allOf: [{$ref: '#/components/schemas/Problem'}]
              description: the error of a failed or cancelled job
    JobStatus:
      type: object
      required: [id, status, created_at, started_at, finished_at, progress, stage, attempt, error, result, links]
      properties:
        id: {type: string}
        status: {$ref: '#/components/schemas/State'}
        created_at: {type: string, format: date-time}
        started_at: {type: string, format: date-time, nullable: true, description: start of the latest attempt}
        finished_at: {type: string, format: date-time, nullable: true}
        progress: {type: number, minimum: 0, maximum: 1, description: 'the fraction the current stage started at'}
        stage:
          type: string
          enum: [queued, parse, arx, markov, era, refinement, validation, diagnosis, uncertainty, report, done]
          description: |
            The stage the job is in (done once it ended). Stages start at fixed fractions of
            progress (parse 0, arx 0.05, markov 0.3, era 0.4, refinement 0.5, validation 0.7,
            uncertainty 0.78, diagnosis 0.85, report 0.97); the recursive and frequency methods
            report their first estimate as arx and their realisation as era.
        attempt: {type: integer, minimum: 1, description: 'run attempt; > 1 after a worker died or a node drained'}
        error:
          type: object
          allOf: [{$ref: '#/components/schemas/Problem'}]
          nullable: true
          description: |
            For failed and cancelled jobs. Kinds: invalid-input (400),
            identification-failed (422, with core_status), unprocessable
            (422: the data parse but a stage cannot run on them, e.g. no
            validation or diagnosis possible), timeout (504,
            the attempt ran past timeout_s), cancelled (409), internal (500).
        result:
          type: object
          allOf: [{$ref: '#/components/schemas/Result'}]
          nullable: true
        timeout_s: {type: number}
        cancel_requested: {type: boolean}
        links:
          type: object
          properties:
            self: {type: string}
            result: {type: string}
            report: {type: string}
            model: {type: string}
    JobSpec:
      type: object
      additionalProperties: false
      required: [dataset]
      properties:
        dataset:
          description: |
            '{"id": "ds_..."} | {"csv": "t,r1,u1,y1\n..."} | {"dt": 0.01, "signals": {...}}'.
            With `method: frequency` the CSV may be frequency-response data instead
            (header `f`, `G{i}{j}_re`/`_im` or `G{i}{j}_mag_db`/`_phase_deg`, optional
            `w`); `dt` is then required (the model is discrete at dt), no holdout,
            no diagnosis; an optional time-domain `validation.dataset` is simulated.
          type: object
        columns:
          type: object
          properties:
            time: {type: string}
            inputs: {type: array, items: {type: string}}
            outputs: {type: array, items: {type: string}}
            references: {type: array, items: {type: string}}
            feedback: {type: array, items: {type: string}}
        dt: {type: number}
        method: {type: string, enum: [auto, ocid, okid, frequency, recursive]}
        order: {oneOf: [{type: string, enum: [auto]}, {type: integer}]}
        markov_order:
          oneOf: [{type: string, enum: [auto]}, {type: integer, minimum: 1}]
          description: |
            ARX (observer) order p of OKID/OCID (and of the OKID/OCID runs inside
            methods recursive and frequency). With `method: frequency` it is the
            older spelling of `frequency.degree`: accepted for it; both given and
            different is 400 naming both fields. Echoed in `result.spec` as null
            for method frequency.
        uncertainty: {type: string, enum: [sandwich, gaussian, "off"], description: 'covariance of the refined model (docs/uncertainty.md): sandwich (default, robust to coloured residuals), gaussian, or off'}
        refine: {type: string, enum: [auto, "on", "off"], description: 'prediction-error refinement of the ERA model, and with method frequency on time data of the model fitted to the Welch FRF (auto: kept when it lowers the one-step cost, and for OKID and frequency on open-loop data also the simulation error on the identification data); not run on FRF data'}
        validation:
          type: object
          description: '{"dataset": {...}} | {"holdout": 0.3}'
        prior_model: {type: object}
        diagnose: {type: boolean}
        simulation: {type: string, enum: [auto, open_loop, closed_loop]}
        timeout_s: {type: number, description: 'run time limit of one attempt [s], default 600'}
        recursive:
          type: object
          additionalProperties: false
          description: |
            Only with `method: recursive` (matchable-observable model, Kalman filter on
            random-walk parameters). Defaults: generic observability indices of the order
            (from OKID/OCID Hankel singular values when `order` is auto); alpha roots = real
            parts of the slowest eigenvalues of the OKID/OCID Kalman predictor A - KC;
            Q_i = R_i/T^2 (mean phi phi^T)^+ with memory T = clamp(N/20, 50, 1000);
            R_i = batch residual variance; instruments auto (the reference r when the data
            have r or u_f: instrumental variables, consistent under feedback; else plain
            least squares); K fitted by Gauss-Newton with the plant fixed. All reported in
            `result.recursive`.
          properties:
            observability_indices: {type: array, items: {type: integer, minimum: 1}}
            alpha_poles: {type: array, items: {type: number}, description: 'real roots of alpha, each in (-1, 1)'}
            memory: {oneOf: [{type: number}, {type: string, enum: [auto, inf]}], description: 'samples; inf = Q = 0'}
            process_noise: {type: array, items: {type: number}, description: 'Q_i = value x I, one per output'}
            measurement_noise: {type: array, items: {type: number}, description: 'R_i, one per output'}
            model_from: {type: string, enum: [batch, recursive], description: 'default batch'}
            instruments: {type: string, enum: [auto, reference, input, none], description: 'default auto'}
        frequency:
          type: object
          additionalProperties: false
          description: |
            Only with `method: frequency` (LMFD/RMFD curve fit, Markov parameters, ERA).
          properties:
            degree: {oneOf: [{type: string, enum: [auto]}, {type: integer, minimum: 1}], description: 'matrix-fraction degree p (default auto: information criterion per form); the top-level markov_order is its older spelling'}
            form: {type: string, enum: [auto, lmfd, rmfd], description: 'auto: both, the better realisation kept'}
            segment_length: {oneOf: [{type: string, enum: [auto]}, {type: integer}], description: 'Welch segment (time data); auto: largest power of two <= N/8'}
            overlap: {type: number, description: 'Welch overlap fraction, default 0.5'}
            use_reference: {type: boolean, description: 'closed-loop data: G = S_yr S_ur^-1 (default true)'}
            refit: {type: boolean, description: 'refit B, D to the FRF with A, C fixed (default true)'}
            sk_iterations: {type: integer, minimum: 0, maximum: 10000, description: 'Sanathanan-Koerner reweightings of the matrix-fraction fit (default 20; 0: the plain linear fit)'}
            refine_iterations: {type: integer, minimum: 0, maximum: 10000, description: 'Levenberg-Marquardt iterations on the weighted FRF output error over a modal realisation (default 100; 0: no refinement). Weights: the FRF data''s w column'}
            weighting: {type: string, enum: [relative, absolute], description: 'the estimation''s error measure: each entry relative to its measured |G| (default; the errors of a measured FRF scale with |G|), or absolute; both times the data''s w column. The reported fit_percent uses w only'}
            allow_unstable: {type: boolean, description: 'let the refinement place poles outside the unit circle (FRFs of open-loop-unstable plants measured in closed loop); default false: stable poles'}
    Warning:
      type: object
      required: [code, detail]
      additionalProperties: false
      description: docs/api.md "Warnings"
      properties:
        code: {type: string, enum: [residuals_not_white, residuals_not_independent, frequency_grid_too_coarse, mode_outside_band], description: 'stable identifier'}
        detail: {type: string, description: 'what was found, with figures'}
    Result:
      type: object
      description: docs/api.md "Result"; more fields may be present. Non-finite numbers are null.
      properties:
        status: {type: string, description: 'core status: success'}
        message: {type: string}
        method: {type: string}
        method_reason: {type: string}
        warnings: {type: array, items: {$ref: '#/components/schemas/Warning'}, description: 'what the user must know about this result (every method; empty when nothing was found)'}
        model: {type: object}
        prior_model: {type: object, nullable: true, description: 'the prior model as given (MODEL, discrete), null without one'}
        hankel_singular_values: {type: array, items: {type: number, nullable: true}}
        hankel: {type: object, description: 'Hankel size and Markov sequence that chose the order'}
        order_selection: {type: object}
        modes: {type: array, items: {type: object}}
        markov_parameters: {type: object}
        validation: {type: object}
        detrend: {type: object, description: 'means removed (u_mean, y_mean, r_mean, uf_mean)'}
        operating_point: {type: object, description: 'the point the model is linear about (u0, y0, r0, uf0)'}
        refinement: {type: object, nullable: true, description: 'status, applied, cost_before, cost_after, iterations, samples, message'}
        controller_route: {type: string, nullable: true, description: 'OCID: how F was found'}
        controller_fit_residual: {type: number, nullable: true}
        identified_controller:
          type: object
          nullable: true
          properties:
            origin: {type: string}
            order: {type: integer}
        diagnosis:
          type: object
          nullable: true
          allOf: [{$ref: '#/components/schemas/Diagnosis'}]
        diagnosis_requested: {type: boolean, description: whether the diagnosis ran}
        uncertainty: {$ref: '#/components/schemas/Uncertainty'}
        data: {type: object, description: dataset summaries and validation_source}
        spec: {type: object, description: 'the spec as understood, defaults filled in'}
        timings_ms: {type: object}
        markov_order:
          type: object
          nullable: true
          description: 'ARX order p with rule and candidates; null for methods recursive and frequency (they run no ARX; see recursive / frequency)'
        arx:
          type: object
          nullable: true
          description: |
            The ARX regression of OKID/OCID: solver, rank, regressors, rows, rcond,
            residual_covariance, feedback_regression, rank_limited, offset. null for
            methods recursive and frequency, which run no ARX: their regression facts
            are in `recursive` (solver, regressors, rows, batch_rank, offset,
            batch_residual_variance) and `frequency` (degree, degree_rule,
            degree_candidates, solver, rank, unknowns, rows).
        recursive:
          type: object
          description: |
            method recursive: t, theta (one row per parameter_names entry, at most 2000
            points), innovation_variance (per output), predicted_innovation_variance,
            observability_indices, alpha (monic, highest power first), alpha_poles,
            alpha_rule, Q_diagonal, Q_rule, memory_samples, R, R_rule, theta_batch,
            theta_final, batch_rank, transient_samples, model_from, A_fixed, C_fixed,
            parameter_change (least-squares change point: detected, change_sample,
            change_time_s, p_value, gain_ratio), and the regression's facts: solver,
            regressors (free parameters per output, next to batch_rank), rows (samples
            after the filter transient), offset (c_i of the chosen theta),
            batch_residual_variance (per output), the instruments (instruments,
            instruments_rule, instrument_lags, instrument_count), stage 2 (theta_refined,
            refinement_passes, prefilter_order, refinement_rule) and K (kalman_gain_rule,
            kalman_criterion_start, kalman_criterion).
        frequency:
          type: object
          description: |
            method frequency: f, channels ("G{i}{j}"), measured and fitted ({re, im}: one
            row per channel), fit_percent (per channel, 100 (1 - ||w (G - G_model)|| /
            ||w G||)), relative_error, weights, source, welch (window, segment_length,
            segments, overlap, resolution_hz, estimator, coherence; null for FRF data),
            form, form_rule, lmfd, rmfd (degree, degree_rule, residuals, canonical check),
            and the chosen fit's facts: degree (p), degree_rule, degree_candidates
            ([{p, score}], empty when the degree was given), solver, rank, unknowns (real
            unknowns over all columns), rows (real equations: 2 x frequencies x inputs
            for the LMFD, x outputs for the RMFD).
    Interval:
      type: object
      description: a 95 % interval, value +- 1.96 std (std null when not determined)
      required: [value, std, interval]
      properties:
        value: {type: number, nullable: true}
        std: {type: number, nullable: true}
        interval: {type: array, minItems: 2, maxItems: 2, items: {type: number, nullable: true}}
    Uncertainty:
      type: object
      description: |
        docs/uncertainty.md. The covariance of the refined innovations-form parameters
        (sandwich or gaussian), or where the refinement did not run (refine off) the
        ERA model's bootstrap covariance, propagated by the delta method. The
        recursive and frequency methods on time data have the refined model's
        covariance as OKID/OCID do, the frequency method on FRF data its fit's
        own (sandwich). `method` null with a `reason` when no covariance is
        given (those two methods without the refinement, noise-free data); `order` is given whenever
        the order was chosen automatically from an ARX model's Hankel singular
        values (OKID/OCID, and the recursive method's order run).
      required: [method, reason, covariance_of, order]
      properties:
        method: {type: string, nullable: true, enum: [sandwich, gaussian, bootstrap]}
        reason: {type: string}
        covariance_of: {type: string}
        parameters: {type: integer}
        free_parameters: {type: integer, description: 'parameters less the n^2 directions of the state basis'}
        samples: {type: integer}
        window: {type: integer, description: 'samples the covariance was computed on; scaled by window/samples for a longer record'}
        lags: {type: integer, nullable: true, description: 'Newey-West lags of the sandwich'}
        ms: {type: number, nullable: true}
        modes:
          type: array
          description: entry for entry with `modes`
          items:
            type: object
            properties:
              frequency_hz: {$ref: '#/components/schemas/Interval'}
              damping_ratio: {$ref: '#/components/schemas/Interval'}
        dc_gain:
          type: object
          nullable: true
          properties:
            value: {type: array, items: {type: array, items: {type: number, nullable: true}}}
            std: {type: array, items: {type: array, items: {type: number, nullable: true}}}
            low: {type: array, items: {type: array, items: {type: number, nullable: true}}}
            high: {type: array, items: {type: array, items: {type: number, nullable: true}}}
        markov_parameters: {type: object, description: 'system_std: std of the model Markov parameters D, CB, CAB, ... (the impulse-response band)'}
        frequency_response:
          type: object
          properties:
            f: {type: array, items: {type: number}}
            channels: {type: string}
            magnitude_db_interval: {type: array, items: {type: array, items: {type: array, items: {type: number, nullable: true}}}}
            phase_deg_interval: {type: array, items: {type: array, items: {type: array, items: {type: number, nullable: true}}}}
        step_response: {type: object, nullable: true, description: 'kind and std (per input, outputs x steps) of the unit step response'}
        validation_band: {type: object, nullable: true, description: 'samples, t, low, high (outputs x points; on long records the lowest low and highest high of each bucket), decimation, envelope'}
        order:
          type: object
          properties:
            method: {type: string, nullable: true}
            reason: {type: string}
            chosen: {type: integer}
            draws: {type: integer}
            frequency: {type: number, nullable: true, description: 'fraction of bootstrap draws choosing the same order'}
            counts: {type: object, additionalProperties: {type: integer}}
            hankel_singular_value_std: {type: array, nullable: true, items: {type: number, nullable: true}}
    Diagnosis:
      type: object
      description: |
        docs/api.md "Diagnosis". The baseline (prior, else identified) simulated as in
        validation; each finding a cause fitted as an extension on the
        identification data, its gain measured on the validation data; best first.
      properties:
        baseline: {type: string, enum: [prior, identified]}
        simulation: {type: string, enum: [open_loop, closed_loop]}
        simulation_reason: {type: string}
        fit_percent_before: {type: array, items: {type: number, nullable: true}}
        input_fit_percent_before: {type: array, items: {type: number, nullable: true}}
        findings:
          type: array
          items:
            type: object
            properties:
              cause:
                type: string
                enum: [none, missing_mode, input_delay, output_offset, input_offset, gain_error,
                       input_saturation, friction, time_variation, periodic_disturbance,
                       output_saturation, dead_zone]
              score: {type: number, nullable: true, description: fraction of the baseline's validation error removed}
              evidence: {type: string}
              parameters: {type: object}
              parameter_intervals:
                type: object
                description: |
                  95 % interval of each numeric parameter (same keys as parameters):
                  [low, high] for a scalar, one [low, high] per entry for a vector; for
                  an integer parameter (samples, change_sample) the set of values. A bound
                  is null where the data do not determine the parameter (a clip limit no
                  sample reaches, the input offsets of a rank-1 B).
              status:
                type: string
                enum: [confirmed, unconfirmed]
                description: |
                  confirmed: significant on the identification data and on the held-out
                  validation data; unconfirmed: significant on the identification data,
                  but the validation data cannot test it (status_reason says why).
              status_reason: {type: string}
              p_value: {type: number, nullable: true, description: significance on the identification data (searches accounted for)}
              held_out_p_value: {type: number, nullable: true, description: held-out test on the validation data}
              fit_percent_after: {type: array, items: {type: number, nullable: true}}
              gain_percent: {type: array, items: {type: number, nullable: true}}
              input_fit_percent_after: {type: array, items: {type: number, nullable: true}}
        extended_model:
          type: object
          description: MODEL (linear part) plus input_delay_samples, input_offset, output_offset,
            input_saturation, dead_zone, output_saturation, friction, change, output_disturbance
            where the finding adds them, and noise_at_nonlinearity (input, velocity, output - the standard
            deviation of the noise before each nonlinearity, whose expectation under it the simulation applies).
        fit_percent_after: {type: array, items: {type: number, nullable: true}}
        input_fit_percent_after: {type: array, items: {type: number, nullable: true}}
        residual: {type: string}
        samples: {type: object}
        screening:
          type: object
          nullable: true
          description: The screen of a long record (null when the identification part is no longer than
            the window), docs/diagnosis.md "Long records". Only the causes that passed were fitted.
          properties:
            samples: {type: integer, description: 'the screening window: the first samples of the identification part'}
            causes:
              type: array
              items:
                type: object
                properties:
                  cause: {type: string}
                  test: {type: string, enum: [probes, residual, fit]}
                  windows:
                    type: array
                    description: the windows screened (a change of the plant is screened on the last one too; the p-value is then the smaller times 2)
                    items: {type: string, enum: [first, last]}
                  p_value: {type: number, nullable: true}
                  passed: {type: boolean}
        plots:
          type: object
          description: |
            What the report draws for the diagnosis, on its validation data and in its frame
            (raw units for a prior baseline, deviations from the operating point for the
            identified one): traces t, measured, baseline, extended (closed loop: input_*),
            residual_before; per finding (order of findings) residual_after and signature
            (a plot {title, x_label, y_label, x, series [{name, y}], x_rules, y_rules, log_y});
            residual_tests {before, after} like validation.residuals. Traces are min/max
            envelopes of at most 2000 points (decimation, envelope).
          properties:
            t: {type: array, items: {type: number, nullable: true}}
            decimation: {type: integer}
            envelope: {type: string, enum: [none, min_max]}
            residual_tests: {type: object}
            findings:
              type: array
              items:
                type: object
                properties:
                  cause: {type: string}
                  residual_after: {type: array, nullable: true, items: {type: array, items: {type: number, nullable: true}}}
                  signature: {type: object, nullable: true}
    Dataset:
      type: object
      required: [id, sha256, samples, dt, columns]
      properties:
        id: {type: string}
        sha256: {type: string, description: SHA-256 of the uploaded bytes}
        samples: {type: integer}
        dt: {type: number}
        t0: {type: number}
        columns:
          type: object
          properties:
            inputs: {type: array, items: {type: string}}
            outputs: {type: array, items: {type: string}}
            references: {type: array, items: {type: string}}
            feedback: {type: array, items: {type: string}}
        content_type: {type: string}
        bytes: {type: integer}
        created_at: {type: string, format: date-time}
        links:
          type: object
          properties:
            self: {type: string}
