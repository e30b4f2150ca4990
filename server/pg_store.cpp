#include "server/pg_store.hpp"

#include <libpq-fe.h>
#include <poll.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <stdexcept>

#include "server/log.hpp"
#include "server/util.hpp"

namespace loopid::server {

namespace {

constexpr const char* kChannel = "loopid_jobs";
/// Advisory lock keys (an arbitrary pair of constants of this program).
constexpr std::int64_t kMigrationLock = 0x6c6f6f7069640001;  // "loopid" 1
constexpr std::int64_t kAdmissionLock = 0x6c6f6f7069640002;  // "loopid" 2

/// SQLSTATE classes of conditions that pass (the request may be retried):
/// 08 connection exception, 53 insufficient resources, 57 operator
/// intervention (shutdown, cannot connect now), 58 system error (I/O), 25006 read-only, 40001/40P01
/// serialisation failure and deadlock.
bool transient_sqlstate(const char* state) {
  if (state == nullptr) return true;  // no result: the connection failed
  const std::string s(state);
  return s.rfind("08", 0) == 0 || s.rfind("53", 0) == 0 || s.rfind("57", 0) == 0 || s.rfind("58", 0) == 0 ||
         s == "25006" || s == "40001" || s == "40P01";
}

/// Schema versions, applied in order; each recorded in loopid_schema.
const char* const kMigrations[] = {
    // 1: jobs, specs and their payloads, results, datasets; the clock; the
    // state-change notification.
    R"sql(
CREATE FUNCTION loopid_now_ms() RETURNS bigint LANGUAGE sql VOLATILE AS
  $$ SELECT (extract(epoch FROM clock_timestamp()) * 1000)::bigint $$;
CREATE TABLE jobs (
  seq bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  id text NOT NULL UNIQUE,
  owner text NOT NULL,
  state text NOT NULL,
  request_id text NOT NULL DEFAULT '',
  idempotency_key text,
  body_sha256 text NOT NULL DEFAULT '',
  created_at bigint NOT NULL,
  started_at bigint,
  finished_at bigint,
  progress double precision NOT NULL DEFAULT 0,
  attempt integer NOT NULL DEFAULT 1,
  timeout_s double precision NOT NULL,
  cancel_requested boolean NOT NULL DEFAULT false,
  error text,
  lease_owner text,
  lease_token text,
  lease_expires_at bigint
);
CREATE UNIQUE INDEX jobs_idempotency ON jobs(owner, idempotency_key) WHERE idempotency_key IS NOT NULL;
CREATE INDEX jobs_queued_seq ON jobs(seq) WHERE state = 'queued';
CREATE INDEX jobs_running_expiry ON jobs(lease_expires_at) WHERE state = 'running';
CREATE INDEX jobs_owner_seq ON jobs(owner, seq);
CREATE INDEX jobs_state ON jobs(state);
CREATE TABLE job_specs (
  job_id text PRIMARY KEY REFERENCES jobs(id),
  spec text NOT NULL
);
CREATE TABLE job_payloads (
  job_id text NOT NULL REFERENCES jobs(id),
  pointer text NOT NULL,
  body bytea NOT NULL,
  PRIMARY KEY (job_id, pointer)
);
CREATE TABLE results (
  job_id text PRIMARY KEY REFERENCES jobs(id),
  result text NOT NULL,
  created_at bigint NOT NULL
);
CREATE TABLE datasets (
  id text PRIMARY KEY,
  owner text NOT NULL,
  sha256 text NOT NULL,
  content_type text NOT NULL,
  body bytea NOT NULL,
  meta text NOT NULL,
  created_at bigint NOT NULL,
  UNIQUE (owner, sha256)
);
CREATE FUNCTION loopid_notify_state() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
  IF TG_OP = 'INSERT' OR NEW.state IS DISTINCT FROM OLD.state THEN
    IF NEW.state <> 'running' THEN
      PERFORM pg_notify('loopid_jobs', NEW.state || ':' || NEW.id);
    END IF;
  END IF;
  RETURN NULL;
END $$;
-- Admission in one call (the caller's statement is its own transaction):
-- the job, its spec and payloads inserted, then the limits counted under an
-- advisory lock; the unique index decides between two submissions of one
-- idempotency key. loopid_probes: the write of a readiness probe.
CREATE FUNCTION loopid_admit(p_lock bigint, p_id text, p_owner text, p_request_id text, p_key text, p_sha text,
                             p_timeout double precision, p_spec text, p_pointers text[], p_bodies bytea[],
                             p_max_queued bigint, p_max_owner bigint) RETURNS text LANGUAGE plpgsql AS $$
BEGIN
  IF p_key IS NOT NULL AND EXISTS (SELECT 1 FROM jobs WHERE owner = p_owner AND idempotency_key = p_key) THEN
    RETURN 'duplicate';
  END IF;
  BEGIN
    INSERT INTO jobs (id, owner, state, request_id, idempotency_key, body_sha256, created_at, timeout_s)
      VALUES (p_id, p_owner, 'queued', p_request_id, p_key, p_sha, loopid_now_ms(), p_timeout)
      ON CONFLICT DO NOTHING;
    IF NOT FOUND THEN
      RETURN 'duplicate';
    END IF;
    INSERT INTO job_specs (job_id, spec) VALUES (p_id, p_spec);
    INSERT INTO job_payloads (job_id, pointer, body)
      SELECT p_id, p, b FROM unnest(p_pointers, p_bodies) AS t(p, b);
    -- The limits, counted once the bulk is written, under a lock held to
    -- the commit: admissions on every replica are serialised here only.
    PERFORM pg_advisory_xact_lock(p_lock);
    IF (SELECT count(*) FROM jobs WHERE state = 'queued' AND id <> p_id) >= p_max_queued THEN
      RAISE EXCEPTION USING ERRCODE = 'LQ001', MESSAGE = 'queue full';
    END IF;
    IF (SELECT count(*) FROM jobs WHERE owner = p_owner AND state IN ('queued', 'running') AND id <> p_id)
        >= p_max_owner THEN
      RAISE EXCEPTION USING ERRCODE = 'LQ002', MESSAGE = 'owner limit';
    END IF;
  EXCEPTION
    -- The block's inserts are undone (a subtransaction), its NOTIFY too.
    WHEN SQLSTATE 'LQ001' THEN RETURN 'queue_full';
    WHEN SQLSTATE 'LQ002' THEN RETURN 'owner_limit';
  END;
  RETURN 'created';
END $$;
CREATE TABLE loopid_probes (
  process text PRIMARY KEY,
  written_at bigint NOT NULL
);
CREATE TRIGGER jobs_notify AFTER INSERT OR UPDATE OF state ON jobs
  FOR EACH ROW EXECUTE FUNCTION loopid_notify_state();
-- A DELETE of a job running on another replica reaches its worker at once.
CREATE FUNCTION loopid_notify_cancel() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
  IF NEW.cancel_requested AND NOT OLD.cancel_requested AND NEW.state = 'running' THEN
    PERFORM pg_notify('loopid_jobs', 'cancel:' || NEW.id);
  END IF;
  RETURN NULL;
END $$;
CREATE TRIGGER jobs_notify_cancel AFTER UPDATE OF cancel_requested ON jobs
  FOR EACH ROW EXECUTE FUNCTION loopid_notify_cancel();
)sql",
};

constexpr const char* kJobColumns =
    "seq, id, owner, state, request_id, COALESCE(idempotency_key, ''), body_sha256, created_at, started_at, "
    "finished_at, progress, attempt, timeout_s, cancel_requested, COALESCE(error, ''), COALESCE(lease_owner, ''), "
    "COALESCE(lease_token, ''), lease_expires_at";

/// A PGresult owned.
class Result {
 public:
  explicit Result(PGresult* r = nullptr) : r_(r) {}
  ~Result() { PQclear(r_); }
  Result(Result&& o) noexcept : r_(o.r_) { o.r_ = nullptr; }
  Result& operator=(Result&& o) noexcept {
    std::swap(r_, o.r_);
    return *this;
  }
  Result(const Result&) = delete;
  Result& operator=(const Result&) = delete;
  PGresult* get() const { return r_; }
  int rows() const { return PQntuples(r_); }
  bool null(int row, int col) const { return PQgetisnull(r_, row, col) != 0; }
  std::string text(int row, int col) const {
    return std::string(PQgetvalue(r_, row, col), static_cast<std::size_t>(PQgetlength(r_, row, col)));
  }
  std::int64_t int64(int row, int col) const { return std::strtoll(PQgetvalue(r_, row, col), nullptr, 10); }
  double real(int row, int col) const { return std::strtod(PQgetvalue(r_, row, col), nullptr); }
  bool boolean(int row, int col) const { return PQgetvalue(r_, row, col)[0] == 't'; }
  std::optional<std::int64_t> optional_int64(int row, int col) const {
    if (null(row, col)) return std::nullopt;
    return int64(row, col);
  }
  /// Rows changed by an UPDATE/INSERT/DELETE.
  long changed() const { return std::strtol(PQcmdTuples(r_), nullptr, 10); }

 private:
  PGresult* r_;
};

/// A parameter: text (format 0, NUL-terminated) or bytes (format 1, bytea).
struct Param {
  std::string value;
  bool null = false, binary = false;
  const std::string* large = nullptr;  ///< bytes not copied (outlives the call)
};
Param text(std::string v) { return Param{std::move(v), false, false, nullptr}; }
Param optional_text(const std::string& v) { return v.empty() ? Param{{}, true, false, nullptr} : text(v); }
Param number(std::int64_t v) { return text(std::to_string(v)); }
Param real(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return text(buf);
}
Param bytes(const std::string& v) { return Param{{}, false, true, &v}; }

void put_int32(std::string* out, std::uint32_t v) {
  for (int shift = 24; shift >= 0; shift -= 8) out->push_back(static_cast<char>((v >> shift) & 0xff));
}

/// A one-dimensional array in PostgreSQL's binary array format (the
/// element type's OID: 25 text, 17 bytea), elements byte for byte.
Param binary_array(std::uint32_t element_oid, const std::vector<const std::string*>& items) {
  Param p{{}, false, true, nullptr};
  std::size_t size = 20;
  for (const std::string* s : items) size += 4 + s->size();
  p.value.reserve(size);
  put_int32(&p.value, items.empty() ? 0 : 1);  // dimensions
  put_int32(&p.value, 0);                      // no nulls
  put_int32(&p.value, element_oid);
  if (!items.empty()) {
    put_int32(&p.value, static_cast<std::uint32_t>(items.size()));
    put_int32(&p.value, 1);  // lower bound
  }
  for (const std::string* s : items) {
    put_int32(&p.value, static_cast<std::uint32_t>(s->size()));
    p.value += *s;
  }
  return p;
}
Param large_text(const std::string& v) { return Param{{}, false, false, &v}; }

JobRecord read_job(const Result& r, int row) {
  JobRecord job;
  job.seq = r.int64(row, 0);
  job.id = r.text(row, 1);
  job.owner = r.text(row, 2);
  job.state = job_state_from_string(r.text(row, 3)).value_or(JobState::kFailed);
  job.request_id = r.text(row, 4);
  job.idempotency_key = r.text(row, 5);
  job.body_sha256 = r.text(row, 6);
  job.created_at = r.int64(row, 7);
  job.started_at = r.optional_int64(row, 8);
  job.finished_at = r.optional_int64(row, 9);
  job.progress = r.real(row, 10);
  job.attempt = static_cast<int>(r.int64(row, 11));
  job.timeout_s = r.real(row, 12);
  job.cancel_requested = r.boolean(row, 13);
  job.error = r.text(row, 14);
  job.lease_owner = r.text(row, 15);
  job.lease_token = r.text(row, 16);
  job.lease_expires_at = r.optional_int64(row, 17);
  return job;
}

PGconn* connect(const std::string& url) {
  // The defaults first: a value in the URL overrides them (expand_dbname).
  // A dead peer (a partition, a crashed host) is noticed within ~30 s:
  // keepalives after 10 s idle, and unacknowledged data times out.
  const char* keys[] = {"connect_timeout", "keepalives_idle", "keepalives_interval", "keepalives_count",
                        "tcp_user_timeout", "fallback_application_name", "dbname", nullptr};
  const char* values[] = {"5", "10", "5", "3", "30000", "loopid-server", url.c_str(), nullptr};
  PGconn* conn = PQconnectdbParams(keys, values, 1);
  return conn;
}

/// host name and process id: who applied a migration.
std::string process_name() {
  char host[256] = {};
  ::gethostname(host, sizeof host - 1);
  return std::string(host) + " pid " + std::to_string(::getpid());
}

std::string connection_error(PGconn* conn) {
  std::string m = conn != nullptr ? PQerrorMessage(conn) : "out of memory";
  while (!m.empty() && (m.back() == '\n' || m.back() == ' ')) m.pop_back();
  return m;
}

}  // namespace

/// A pooled connection for one call: statements, transactions, and the
/// mapping of failures to StoreUnavailable / runtime_error.
class PgStore::Connection {
 public:
  explicit Connection(PgStore& store) : store_(store), pooled_(store.acquire()), conn_(pooled_->conn) {}
  ~Connection() {
    if (in_transaction_) PQclear(PQexec(conn_, "ROLLBACK"));
    store_.give_back(pooled_);
  }
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  Result exec(const char* sql, const std::vector<Param>& params = {}, bool binary_result = false) {
    std::vector<const char*> values(params.size());
    std::vector<int> lengths(params.size()), formats(params.size());
    for (std::size_t i = 0; i < params.size(); ++i) {
      const Param& p = params[i];
      const std::string& v = p.large != nullptr ? *p.large : p.value;
      values[i] = p.null ? nullptr : v.c_str();
      lengths[i] = static_cast<int>(v.size());
      formats[i] = p.binary ? 1 : 0;
    }
    // Prepared once per connection: planned once, not at every call.
    auto it = pooled_->prepared.find(sql);
    if (it == pooled_->prepared.end()) {
      const std::string name = "s" + std::to_string(pooled_->prepared.size());
      Result prep(PQprepare(conn_, name.c_str(), sql, static_cast<int>(params.size()), nullptr));
      if (PQresultStatus(prep.get()) != PGRES_COMMAND_OK) fail(prep.get(), sql);
      it = pooled_->prepared.emplace(sql, name).first;
    }
    Result r(PQexecPrepared(conn_, it->second.c_str(), static_cast<int>(params.size()), values.data(), lengths.data(),
                            formats.data(), binary_result ? 1 : 0));
    const ExecStatusType st = PQresultStatus(r.get());
    if (st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK) return r;
    fail(r.get(), sql);
  }
  /// Several statements, no parameters (the simple query protocol).
  void exec_script(const char* sql) {
    Result r(PQexec(conn_, sql));
    if (PQresultStatus(r.get()) != PGRES_COMMAND_OK && PQresultStatus(r.get()) != PGRES_TUPLES_OK) fail(r.get(), sql);
  }
  void begin() {
    exec("BEGIN");
    in_transaction_ = true;
  }
  void commit() {
    exec("COMMIT");
    in_transaction_ = false;
  }
 private:
  [[noreturn]] void fail(PGresult* r, const char* sql) {
    const char* state = r != nullptr ? PQresultErrorField(r, PG_DIAG_SQLSTATE) : nullptr;
    std::string message = r != nullptr ? PQresultErrorMessage(r) : "";
    if (message.empty()) message = connection_error(conn_);
    while (!message.empty() && (message.back() == '\n' || message.back() == ' ')) message.pop_back();
    std::string what = std::string("postgresql: ") + message;
    const std::string first(sql, std::min<std::size_t>(std::strlen(sql), 40));
    what += " (in: " + first + (std::strlen(sql) > 40 ? "...)" : ")");
    if (PQstatus(conn_) != CONNECTION_OK || transient_sqlstate(state)) {
      store_.failed_ = true;
      ++store_.outages_;
      throw StoreUnavailable(what);
    }
    throw std::runtime_error(what);
  }

  PgStore& store_;
  Pooled* pooled_;
  PGconn* conn_;
  bool in_transaction_ = false;
};

PgStore::PgStore(const std::string& url, const StoreOptions& options) : url_(url), options_(options) {
  const int size = std::max(1, options.pool_size);
  auto close_all = [&] {
    for (auto& o : all_) PQfinish(o->conn);
  };
  for (int i = 0; i < size; ++i) {
    PGconn* c = connect(url_);
    if (PQstatus(c) != CONNECTION_OK) {
      const std::string why = connection_error(c);
      PQfinish(c);
      close_all();
      throw std::runtime_error("cannot connect to PostgreSQL: " + why);
    }
    all_.push_back(std::make_unique<Pooled>());
    all_.back()->conn = c;
    idle_.push_back(all_.back().get());
  }
  try {
    migrate();
  } catch (const std::exception& e) {
    close_all();
    throw std::runtime_error(std::string("cannot migrate the PostgreSQL store: ") + e.what());
  }
  listener_ = std::thread([this] { listener_loop(); });
}

PgStore::~PgStore() {
  stop_ = true;
  if (listener_.joinable()) listener_.join();
  for (auto& c : all_) PQfinish(c->conn);
}

namespace {
thread_local bool t_priority = false;
}  // namespace

void PgStore::prioritise_current_thread() { t_priority = true; }

PgStore::Pooled* PgStore::acquire() {
  Pooled* c = nullptr;
  {
    // The last two idle connections are for the workers and the keeper.
    const std::size_t keep = t_priority ? 0 : std::min<std::size_t>(2, all_.size() - 1);
    std::unique_lock<std::mutex> lock(pool_mutex_);
    if (!pool_cv_.wait_for(lock, std::chrono::seconds(30), [&] { return idle_.size() > keep; }))
      throw StoreUnavailable("postgresql: no pooled connection free for 30 s (raise --store-pool)");
    c = idle_.back();
    idle_.pop_back();
  }
  // A connection the server closed (a restart) still reads OK until its
  // pending input is consumed; after an outage, until it is used.
  const std::uint64_t outages = outages_.load();
  if (PQstatus(c->conn) == CONNECTION_OK) PQconsumeInput(c->conn);
  if (PQstatus(c->conn) == CONNECTION_OK && c->checked != outages) {
    PGresult* r = PQexec(c->conn, "");
    PQclear(r);
  }
  if (PQstatus(c->conn) != CONNECTION_OK) {
    c->prepared.clear();  // a new session
    PQreset(c->conn);
    if (PQstatus(c->conn) != CONNECTION_OK) {
      const std::string why = connection_error(c->conn);
      give_back(c);
      failed_ = true;
      ++outages_;
      throw StoreUnavailable("postgresql: cannot reconnect: " + why);
    }
  }
  c->checked = outages;
  return c;
}

void PgStore::give_back(Pooled* conn) {
  {
    std::lock_guard<std::mutex> lock(pool_mutex_);
    idle_.push_back(conn);
  }
  pool_cv_.notify_all();  // a waiter whose reserve rule lets it take this one
}

void PgStore::migrate() {
  Connection c(*this);
  c.begin();
  // Serialises replicas starting at once: the second waits here, then
  // finds every version applied.
  c.exec("SELECT pg_advisory_xact_lock($1)", {number(kMigrationLock)});
  c.exec("SET LOCAL client_min_messages = warning");
  c.exec(
      "CREATE TABLE IF NOT EXISTS loopid_schema (version integer PRIMARY KEY, applied_at timestamptz NOT NULL "
      "DEFAULT now(), applied_by text NOT NULL)");
  const Result v = c.exec("SELECT COALESCE(max(version), 0) FROM loopid_schema");
  const std::int64_t version = v.int64(0, 0);
  const std::int64_t latest = static_cast<std::int64_t>(sizeof(kMigrations) / sizeof(kMigrations[0]));
  if (version > latest)
    throw std::runtime_error("schema version " + std::to_string(version) + " is newer than this program (" +
                             std::to_string(latest) + ")");
  for (std::int64_t k = version; k < latest; ++k) {
    c.exec_script(kMigrations[k]);
    c.exec("INSERT INTO loopid_schema (version, applied_by) VALUES ($1, $2)",
           {number(k + 1), text(process_name())});
  }
  c.commit();
  if (version < latest)
    log::info("PostgreSQL store migrated", {{"from_version", version}, {"to_version", latest}});
}

void PgStore::subscribe(std::function<void(StoreEvent, const std::string&)> on_event) {
  std::lock_guard<std::mutex> lock(subscriber_mutex_);
  subscriber_ = std::move(on_event);
}

void PgStore::listener_loop() {
  PGconn* conn = nullptr;
  int backoff_ms = 100, idle_polls = 0;
  auto deliver = [&](StoreEvent e, const std::string& id) {
    std::lock_guard<std::mutex> lock(subscriber_mutex_);
    if (subscriber_) subscriber_(e, id);
  };
  while (!stop_) {
    if (conn == nullptr || PQstatus(conn) != CONNECTION_OK) {
      // The listener notices a restart of the database even when no call
      // failed: the pooled connections are checked before their next use.
      if (conn != nullptr) ++outages_;
      if (conn != nullptr) PQfinish(conn);
      conn = connect(url_);
      bool ok = PQstatus(conn) == CONNECTION_OK;
      if (ok) {
        Result r(PQexec(conn, (std::string("LISTEN ") + kChannel).c_str()));
        ok = PQresultStatus(r.get()) == PGRES_COMMAND_OK;
      }
      if (!ok) {
        for (int waited = 0; waited < backoff_ms && !stop_; waited += 50)
          std::this_thread::sleep_for(std::chrono::milliseconds(50));
        backoff_ms = std::min(backoff_ms * 2, 2000);
        continue;
      }
      backoff_ms = 100;
      // Events may have been missed while not listening.
      deliver(StoreEvent::kJobQueued, "");
      deliver(StoreEvent::kJobEnded, "");
    }
    pollfd pfd{PQsocket(conn), POLLIN, 0};
    const int ready = ::poll(&pfd, 1, 200);
    if (ready < 0) continue;
    if (ready == 0 && ++idle_polls >= 150) {
      // Every 30 s idle: a statement, so that a half-open connection is
      // noticed (it fails, or tcp_user_timeout ends it) and re-established.
      idle_polls = 0;
      PQclear(PQexec(conn, "SELECT 1"));
      continue;
    }
    if (ready > 0) idle_polls = 0;
    if (ready > 0 && PQconsumeInput(conn) == 0) {
      // Broken (or the socket in an error state): a new connection above.
      ++outages_;
      PQfinish(conn);
      conn = nullptr;
      continue;
    }
    bool queued = false;
    std::string last_queued;
    while (PGnotify* n = PQnotifies(conn)) {
      // "state:id"
      const std::string payload = n->extra;
      PQfreemem(n);
      const std::size_t colon = payload.find(':');
      const std::string id = colon == std::string::npos ? std::string() : payload.substr(colon + 1);
      if (payload.compare(0, colon, "queued") == 0) {
        // Idle workers are woken once per batch (the id of its last job).
        queued = true;
        last_queued = id;
      } else if (payload.compare(0, colon, "cancel") == 0) {
        deliver(StoreEvent::kCancelRequested, id);
      } else {
        deliver(StoreEvent::kJobEnded, id);
      }
    }
    if (queued) deliver(StoreEvent::kJobQueued, last_queued);
  }
  if (conn != nullptr) PQfinish(conn);
}

bool PgStore::ping() {
  try {
    Connection c(*this);
    c.exec("SELECT 1");
    if (failed_) {
      // Ready again only when the database takes a write (a standby, a full
      // disk refuse it).
      c.exec("INSERT INTO loopid_probes (process, written_at) VALUES ($1, loopid_now_ms()) "
             "ON CONFLICT (process) DO UPDATE SET written_at = excluded.written_at",
             {text(process_name())});
      failed_ = false;
    }
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

AdmitResult PgStore::create_job(const NewJob& job, int max_queued, int max_owner_active) {
  std::vector<const std::string*> pointers, bodies;
  for (const auto& payload : job.payloads) {
    pointers.push_back(&payload.pointer);
    bodies.push_back(&payload.text);
  }
  Connection c(*this);
  const Result r = c.exec(
      "SELECT loopid_admit($1, $2, $3, $4, $5, $6, $7, $8, $9::text[], $10::bytea[], $11, $12)",
      {number(kAdmissionLock), text(job.id), text(job.owner), text(job.request_id), optional_text(job.idempotency_key),
       text(job.body_sha256), real(job.timeout_s), large_text(job.spec), binary_array(25, pointers),
       binary_array(17, bodies), number(max_queued), number(max_owner_active)});
  const std::string outcome = r.text(0, 0);
  if (outcome == "created") return AdmitResult::kCreated;
  if (outcome == "queue_full") return AdmitResult::kQueueFull;
  if (outcome == "owner_limit") return AdmitResult::kOwnerLimit;
  return AdmitResult::kDuplicateKey;
}

std::optional<JobRecord> PgStore::get_job(const std::string& id) {
  Connection c(*this);
  const Result r = c.exec((std::string("SELECT ") + kJobColumns + " FROM jobs WHERE id = $1").c_str(), {text(id)});
  if (r.rows() == 0) return std::nullopt;
  return read_job(r, 0);
}

std::optional<std::string> PgStore::get_spec(const std::string& id) {
  Connection c(*this);
  const Result r = c.exec("SELECT spec FROM job_specs WHERE job_id = $1", {text(id)});
  if (r.rows() == 0) return std::nullopt;
  return r.text(0, 0);
}

std::vector<SpecPayload> PgStore::get_spec_payloads(const std::string& id) {
  Connection c(*this);
  // Binary results: the bytea comes back as its bytes, text as its bytes.
  const Result r = c.exec("SELECT pointer, body FROM job_payloads WHERE job_id = $1 ORDER BY pointer", {text(id)}, true);
  std::vector<SpecPayload> out;
  for (int i = 0; i < r.rows(); ++i) out.push_back({r.text(i, 0), r.text(i, 1)});
  return out;
}

std::optional<JobRecord> PgStore::find_by_idempotency_key(const std::string& owner, const std::string& key) {
  Connection c(*this);
  const Result r = c.exec((std::string("SELECT ") + kJobColumns + " FROM jobs WHERE owner = $1 AND idempotency_key = $2").c_str(),
                          {text(owner), text(key)});
  if (r.rows() == 0) return std::nullopt;
  return read_job(r, 0);
}

ListPage PgStore::list_jobs(const ListQuery& query) {
  Connection c(*this);
  std::string sql = std::string("SELECT ") + kJobColumns + " FROM jobs WHERE seq < $1";
  std::vector<Param> params{number(query.before_seq.value_or(INT64_MAX))};
  if (!query.all_owners) {
    params.push_back(text(query.owner));
    sql += " AND owner = $" + std::to_string(params.size());
  }
  if (query.state) {
    params.push_back(text(to_string(*query.state)));
    sql += " AND state = $" + std::to_string(params.size());
  }
  params.push_back(number(query.page_size + 1));
  sql += " ORDER BY seq DESC LIMIT $" + std::to_string(params.size());
  const Result r = c.exec(sql.c_str(), params);
  ListPage page;
  for (int i = 0; i < r.rows(); ++i) page.jobs.push_back(read_job(r, i));
  if (page.jobs.size() > static_cast<std::size_t>(query.page_size)) {
    page.jobs.pop_back();
    page.next_before_seq = page.jobs.back().seq;
  }
  return page;
}

std::map<JobState, std::int64_t> PgStore::count_by_state() {
  Connection c(*this);
  std::map<JobState, std::int64_t> counts;
  for (JobState st : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded, JobState::kFailed,
                      JobState::kCancelled})
    counts[st] = 0;
  const Result r = c.exec("SELECT state, count(*) FROM jobs GROUP BY state");
  for (int i = 0; i < r.rows(); ++i)
    if (auto st = job_state_from_string(r.text(i, 0))) counts[*st] = r.int64(i, 1);
  return counts;
}

std::optional<JobRecord> PgStore::claim_next(const Lease& lease, std::int64_t now) {
  Connection c(*this);
  const Result r = c.exec(
      (std::string("UPDATE jobs SET state = 'running', started_at = loopid_now_ms(), progress = 0, lease_owner = $1, "
                   "lease_token = $2, lease_expires_at = loopid_now_ms() + $3 WHERE seq = (SELECT seq FROM jobs "
                   "WHERE state = 'queued' ORDER BY seq LIMIT 1 FOR UPDATE SKIP LOCKED) RETURNING ") +
       kJobColumns)
          .c_str(),
      {text(lease.owner), text(lease.token), number(std::max<std::int64_t>(0, lease.expires_at - now))});
  if (r.rows() == 0) return std::nullopt;
  return read_job(r, 0);
}

bool PgStore::heartbeat(const std::string& job_id, const std::string& lease_token, std::int64_t new_expiry,
                        bool* cancel_requested) {
  Connection c(*this);
  const Result r = c.exec(
      "UPDATE jobs SET lease_expires_at = loopid_now_ms() + $3 WHERE id = $1 AND state = 'running' AND "
      "lease_token = $2 RETURNING cancel_requested",
      {text(job_id), text(lease_token), number(std::max<std::int64_t>(0, new_expiry - now_ms()))});
  if (r.rows() == 0) return false;
  if (cancel_requested != nullptr) *cancel_requested = r.boolean(0, 0);
  return true;
}

void PgStore::set_progress(const std::string& job_id, const std::string& lease_token, double progress) {
  Connection c(*this);
  c.exec("UPDATE jobs SET progress = $3 WHERE id = $1 AND state = 'running' AND lease_token = $2",
         {text(job_id), text(lease_token), real(progress)});
}

bool PgStore::finish_job(const std::string& job_id, const std::string& lease_token, const std::string& result,
                         std::int64_t /*now*/) {
  Connection c(*this);
  // One statement: the end under the token and the result, written once per
  // job (a re-run after a lost lease cannot add a second one).
  const Result r = c.exec(
      "WITH ended AS (UPDATE jobs SET state = 'succeeded', finished_at = loopid_now_ms(), progress = 1, error = NULL, "
      "lease_owner = NULL, lease_token = NULL, lease_expires_at = NULL WHERE id = $1 AND state = 'running' AND "
      "lease_token = $2 RETURNING id, finished_at), "
      "stored AS (INSERT INTO results (job_id, result, created_at) SELECT id, $3, finished_at FROM ended "
      "ON CONFLICT DO NOTHING) SELECT count(*) FROM ended",
      {text(job_id), text(lease_token), large_text(result)});
  return r.int64(0, 0) == 1;
}

bool PgStore::fail_job(const std::string& job_id, const std::string& lease_token, JobState final_state,
                       const std::string& problem, std::int64_t /*now*/) {
  Connection c(*this);
  return c.exec(
              "UPDATE jobs SET state = $3, finished_at = loopid_now_ms(), error = $4, lease_owner = NULL, "
              "lease_token = NULL, lease_expires_at = NULL WHERE id = $1 AND state = 'running' AND lease_token = $2",
              {text(job_id), text(lease_token), text(to_string(final_state)), text(problem)})
             .changed() == 1;
}

bool PgStore::release_job(const std::string& job_id, const std::string& lease_token) {
  Connection c(*this);
  return c.exec(
              "UPDATE jobs SET state = 'queued', attempt = attempt + 1, progress = 0, started_at = NULL, "
              "lease_owner = NULL, lease_token = NULL, lease_expires_at = NULL WHERE id = $1 AND state = 'running' "
              "AND lease_token = $2",
              {text(job_id), text(lease_token)})
             .changed() == 1;
}

std::optional<JobState> PgStore::request_cancel(const std::string& job_id, const std::string& problem,
                                                std::int64_t /*now*/) {
  Connection c(*this);
  c.begin();
  const Result s = c.exec("SELECT state FROM jobs WHERE id = $1 FOR UPDATE", {text(job_id)});
  if (s.rows() == 0) return std::nullopt;
  JobState state = job_state_from_string(s.text(0, 0)).value_or(JobState::kFailed);
  if (state == JobState::kQueued) {
    c.exec("UPDATE jobs SET state = 'cancelled', cancel_requested = true, finished_at = loopid_now_ms(), error = $2 "
           "WHERE id = $1",
           {text(job_id), text(problem)});
    state = JobState::kCancelled;
  } else if (state == JobState::kRunning) {
    c.exec("UPDATE jobs SET cancel_requested = true WHERE id = $1", {text(job_id)});
  }
  c.commit();
  return state;
}

std::optional<std::string> PgStore::get_result(const std::string& job_id) {
  Connection c(*this);
  const Result r = c.exec("SELECT result FROM results WHERE job_id = $1", {text(job_id)});
  if (r.rows() == 0) return std::nullopt;
  return r.text(0, 0);
}

std::vector<std::string> PgStore::requeue_abandoned(std::int64_t /*now*/, bool all_running) {
  Connection c(*this);
  c.begin();
  // Expiry by the database's clock; SKIP LOCKED: a row another replica is
  // changing right now (its heartbeat or finish) is left to it.
  const Result r = c.exec(
      "UPDATE jobs SET state = 'queued', attempt = attempt + 1, progress = 0, started_at = NULL, lease_owner = NULL, "
      "lease_token = NULL, lease_expires_at = NULL WHERE seq IN (SELECT seq FROM jobs WHERE state = 'running' AND "
      "($1 OR lease_expires_at IS NULL OR lease_expires_at < loopid_now_ms()) FOR UPDATE SKIP LOCKED) RETURNING id",
      {text(all_running ? "true" : "false")});
  std::vector<std::string> ids;
  for (int i = 0; i < r.rows(); ++i) ids.push_back(r.text(i, 0));
  // A job cancelled while its worker was gone ends cancelled instead of running again.
  c.exec(
      "UPDATE jobs SET state = 'cancelled', finished_at = loopid_now_ms(), error = COALESCE(error, "
      "'{\"type\":\"urn:loopid:problem:cancelled\",\"title\":\"Job cancelled\",\"status\":409}') "
      "WHERE state = 'queued' AND cancel_requested");
  c.commit();
  return ids;
}

namespace {

/// The dataset row matching `where` (binary results: the body as its bytes).
std::optional<DatasetRecord> find_dataset(PgStore::Connection& c, const std::string& where,
                                          const std::vector<Param>& params, bool with_body) {
  const Result r = c.exec(("SELECT id, owner, sha256, content_type, meta, created_at::text" +
                           std::string(with_body ? ", body" : "") + " FROM datasets WHERE " + where)
                              .c_str(),
                          params, true);
  if (r.rows() == 0) return std::nullopt;
  DatasetRecord d;
  d.id = r.text(0, 0);
  d.owner = r.text(0, 1);
  d.sha256 = r.text(0, 2);
  d.content_type = r.text(0, 3);
  d.meta = r.text(0, 4);
  d.created_at = std::strtoll(r.text(0, 5).c_str(), nullptr, 10);
  if (with_body) d.body = r.text(0, 6);
  return d;
}

}  // namespace

DatasetRecord PgStore::put_dataset(const DatasetRecord& dataset, bool* created) {
  Connection c(*this);
  const Result ins = c.exec(
      "INSERT INTO datasets (id, owner, sha256, content_type, body, meta, created_at) VALUES ($1, $2, $3, $4, $5, $6, "
      "loopid_now_ms()) ON CONFLICT (owner, sha256) DO NOTHING",
      {text(dataset.id), text(dataset.owner), text(dataset.sha256), text(dataset.content_type), bytes(dataset.body),
       text(dataset.meta)});
  if (created != nullptr) *created = ins.changed() == 1;
  // The stored record (the existing one when the bytes were there already).
  std::optional<DatasetRecord> d =
      find_dataset(c, "owner = $1 AND sha256 = $2", {text(dataset.owner), text(dataset.sha256)}, false);
  if (!d) throw std::runtime_error("postgresql: the dataset just stored is not found");
  if (d->id == dataset.id) d->body = dataset.body;
  return *d;
}

std::optional<DatasetRecord> PgStore::get_dataset(const std::string& id) {
  Connection c(*this);
  return find_dataset(c, "id = $1", {text(id)}, true);
}

}  // namespace loopid::server
