#include "server/sqlite_store.hpp"

#include <atomic>

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <limits>
#include <stdexcept>

#include "server/pg_store.hpp"
#include "server/util.hpp"

namespace loopid::server {

const char* to_string(JobState state) {
  switch (state) {
    case JobState::kQueued: return "queued";
    case JobState::kRunning: return "running";
    case JobState::kSucceeded: return "succeeded";
    case JobState::kFailed: return "failed";
    case JobState::kCancelled: return "cancelled";
  }
  return "unknown";
}

std::optional<JobState> job_state_from_string(const std::string& text) {
  for (JobState s : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded, JobState::kFailed,
                     JobState::kCancelled}) {
    if (text == to_string(s)) return s;
  }
  return std::nullopt;
}

namespace {

/// Set by an operational failure (disk full, I/O error, busy, read-only);
/// cleared by the probe write of SqliteStore::ping.
std::atomic<bool> g_write_failed{false};

/// Throws for a failed SQLite call: StoreUnavailable for conditions of the
/// machine that pass (the request may be retried), runtime_error otherwise.
[[noreturn]] void throw_sqlite(sqlite3* db, int rc, const std::string& what) {
  const std::string text = what + ": " + (db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc));
  switch (rc & 0xff) {
    case SQLITE_FULL:
    case SQLITE_IOERR:
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
    case SQLITE_READONLY:
    case SQLITE_CANTOPEN:
    case SQLITE_NOMEM:
    case SQLITE_PROTOCOL:
      g_write_failed = true;
      throw StoreUnavailable(text);
    default:
      throw std::runtime_error(text);
  }
}

class Statement {
 public:
  Statement(sqlite3* db, const char* sql) : db_(db) {
    if (const int rc = sqlite3_prepare_v2(db, sql, -1, &stmt_, nullptr); rc != SQLITE_OK) {
      throw_sqlite(db, rc, "sqlite prepare failed");
    }
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  /// Binds a copy of the text (safe with temporaries).
  Statement& bind(int index, const std::string& value) {
    check(sqlite3_bind_text64(stmt_, index, value.data(), value.size(), SQLITE_TRANSIENT, SQLITE_UTF8));
    return *this;
  }
  /// Binds large text without copying: `value` must outlive the step.
  Statement& bind_large(int index, const std::string& value) {
    check(sqlite3_bind_text64(stmt_, index, value.data(), value.size(), SQLITE_STATIC, SQLITE_UTF8));
    return *this;
  }
  Statement& bind(int index, std::int64_t value) {
    check(sqlite3_bind_int64(stmt_, index, value));
    return *this;
  }
  Statement& bind(int index, double value) {
    check(sqlite3_bind_double(stmt_, index, value));
    return *this;
  }
  Statement& bind_null(int index) {
    check(sqlite3_bind_null(stmt_, index));
    return *this;
  }
  Statement& bind_optional(int index, const std::string& value) {
    return value.empty() ? bind_null(index) : bind(index, value);
  }

  /// True when a row is available, false when done.
  bool step() {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    throw_sqlite(db_, rc, "sqlite step failed");
  }
  /// Steps and reports a constraint violation as false instead of throwing.
  bool step_unless_constraint() {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_DONE || rc == SQLITE_ROW) return true;
    if ((rc & 0xff) == SQLITE_CONSTRAINT) return false;
    throw_sqlite(db_, rc, "sqlite step failed");
  }

  std::string text(int col) const {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(stmt_, col));
    if (p == nullptr) return {};
    return std::string(p, static_cast<std::size_t>(sqlite3_column_bytes(stmt_, col)));
  }
  std::string blob(int col) const {
    const auto* p = static_cast<const char*>(sqlite3_column_blob(stmt_, col));
    if (p == nullptr) return {};
    return std::string(p, static_cast<std::size_t>(sqlite3_column_bytes(stmt_, col)));
  }
  std::int64_t int64(int col) const { return sqlite3_column_int64(stmt_, col); }
  double real(int col) const { return sqlite3_column_double(stmt_, col); }
  bool is_null(int col) const { return sqlite3_column_type(stmt_, col) == SQLITE_NULL; }
  std::optional<std::int64_t> optional_int64(int col) const {
    if (is_null(col)) return std::nullopt;
    return int64(col);
  }

 private:
  void check(int rc) {
    if (rc != SQLITE_OK) throw_sqlite(db_, rc, "sqlite bind failed");
  }
  sqlite3* db_;
  sqlite3_stmt* stmt_ = nullptr;
};

/// BEGIN IMMEDIATE ... COMMIT; rolls back when left without commit.
class Transaction {
 public:
  explicit Transaction(sqlite3* db) : db_(db) { run("BEGIN IMMEDIATE"); }
  ~Transaction() {
    if (!done_) sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  }
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  void commit() {
    run("COMMIT");
    done_ = true;
  }

 private:
  void run(const char* sql) {
    if (const int rc = sqlite3_exec(db_, sql, nullptr, nullptr, nullptr); rc != SQLITE_OK) {
      throw_sqlite(db_, rc, std::string("sqlite ") + sql + " failed");
    }
  }
  sqlite3* db_;
  bool done_ = false;
};

/// Writes `bytes` into the zeroblob of `column` in the row `rowid` of
/// `table` just inserted: the bytes go straight into the pages, with no
/// record-sized copy (binding a large blob builds the whole record in a
/// fresh allocation first, one page fault per 4 KiB of upload).
void write_blob(sqlite3* db, const char* table, const char* column, sqlite3_int64 rowid, const std::string& bytes) {
  if (bytes.empty()) return;
  if (bytes.size() > static_cast<std::size_t>(std::numeric_limits<int>::max())) {
    throw std::runtime_error("sqlite blob write failed: " + std::to_string(bytes.size()) + " bytes is above 2 GiB");
  }
  sqlite3_blob* blob = nullptr;
  int rc = sqlite3_blob_open(db, "main", table, column, rowid, 1, &blob);
  if (rc == SQLITE_OK) rc = sqlite3_blob_write(blob, bytes.data(), static_cast<int>(bytes.size()), 0);
  const int closed = sqlite3_blob_close(blob);
  if (rc == SQLITE_OK) rc = closed;
  if (rc != SQLITE_OK) throw_sqlite(db, rc, "sqlite blob write failed");
}

constexpr const char* kJobColumns =
    "seq, id, owner, state, request_id, idempotency_key, body_sha256, created_at, started_at, finished_at, "
    "progress, attempt, timeout_s, cancel_requested, error, lease_owner, lease_token, lease_expires_at";

JobRecord read_job(const Statement& s) {
  JobRecord job;
  job.seq = s.int64(0);
  job.id = s.text(1);
  job.owner = s.text(2);
  job.state = job_state_from_string(s.text(3)).value_or(JobState::kFailed);
  job.request_id = s.text(4);
  job.idempotency_key = s.text(5);
  job.body_sha256 = s.text(6);
  job.created_at = s.int64(7);
  job.started_at = s.optional_int64(8);
  job.finished_at = s.optional_int64(9);
  job.progress = s.real(10);
  job.attempt = static_cast<int>(s.int64(11));
  job.timeout_s = s.real(12);
  job.cancel_requested = s.int64(13) != 0;
  job.error = s.text(14);
  job.lease_owner = s.text(15);
  job.lease_token = s.text(16);
  job.lease_expires_at = s.optional_int64(17);
  return job;
}

/// Schema versions, applied in order; PRAGMA user_version = number applied.
const char* const kMigrations[] = {
    // 1: jobs, their specs and results, datasets.
    R"sql(
CREATE TABLE jobs (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  id TEXT NOT NULL UNIQUE,
  owner TEXT NOT NULL,
  state TEXT NOT NULL,
  request_id TEXT NOT NULL DEFAULT '',
  idempotency_key TEXT,
  body_sha256 TEXT NOT NULL DEFAULT '',
  created_at INTEGER NOT NULL,
  started_at INTEGER,
  finished_at INTEGER,
  progress REAL NOT NULL DEFAULT 0,
  attempt INTEGER NOT NULL DEFAULT 1,
  timeout_s REAL NOT NULL,
  cancel_requested INTEGER NOT NULL DEFAULT 0,
  error TEXT,
  lease_owner TEXT,
  lease_token TEXT,
  lease_expires_at INTEGER
);
CREATE UNIQUE INDEX jobs_idempotency ON jobs(owner, idempotency_key) WHERE idempotency_key IS NOT NULL;
CREATE INDEX jobs_state_seq ON jobs(state, seq);
CREATE INDEX jobs_owner_seq ON jobs(owner, seq);
CREATE TABLE job_specs (
  job_id TEXT PRIMARY KEY REFERENCES jobs(id),
  spec TEXT NOT NULL
);
CREATE TABLE results (
  job_id TEXT PRIMARY KEY REFERENCES jobs(id),
  result TEXT NOT NULL,
  created_at INTEGER NOT NULL
);
CREATE TABLE datasets (
  id TEXT PRIMARY KEY,
  owner TEXT NOT NULL,
  sha256 TEXT NOT NULL,
  content_type TEXT NOT NULL,
  body BLOB NOT NULL,
  meta TEXT NOT NULL,
  created_at INTEGER NOT NULL,
  UNIQUE (owner, sha256)
);
)sql",
    // 2: the long strings of a job spec (uploaded CSV bodies) as raw bytes;
    // the row the WAL syncer writes to restart the WAL after a checkpoint.
    R"sql(
CREATE TABLE job_payloads (
  job_id TEXT NOT NULL REFERENCES jobs(id),
  pointer TEXT NOT NULL,
  body BLOB NOT NULL,
  PRIMARY KEY (job_id, pointer)
);
CREATE TABLE wal_syncs (
  id INTEGER PRIMARY KEY CHECK (id = 1),
  synced_at INTEGER NOT NULL
);
)sql",
};

}  // namespace

SqliteStore::SqliteStore(const std::string& path, const StoreOptions& options) : path_(path), options_(options) {
  namespace fs = std::filesystem;
  const fs::path file(path);
  std::error_code ec;
  if (file.has_parent_path()) {
    fs::create_directories(file.parent_path(), ec);
    if (ec) throw std::runtime_error("cannot create store directory " + file.parent_path().string() + ": " + ec.message());
  }
  const std::string lock_path = path + ".lock";
  lock_fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0600);
  if (lock_fd_ < 0) throw std::runtime_error("cannot open lock file " + lock_path + ": " + std::strerror(errno));
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    ::close(lock_fd_);
    lock_fd_ = -1;
    throw std::runtime_error("store " + path + " is in use by another process (lock " + lock_path + " is held)");
  }
  const int rc = sqlite3_open_v2(path.c_str(), &db_,
                                 SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    std::string message = db_ != nullptr ? sqlite3_errmsg(db_) : sqlite3_errstr(rc);
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error("cannot open SQLite store " + path + ": " + message);
  }
  sqlite3_busy_timeout(db_, 5000);
  try {
    // 64 KiB pages (only a new, empty file takes them): an uploaded CSV is
    // stored in a few large pages instead of hundreds of 4 KiB ones, each
    // of them a separate write into the WAL.
    exec("PRAGMA page_size=65536");
    exec("PRAGMA journal_mode=WAL");
    exec("PRAGMA synchronous=FULL");
    durable_sync_ = true;
    exec("PRAGMA foreign_keys=ON");
    migrate();
    // Checkpoints run on the syncer's connection, never inside a commit.
    sqlite3_wal_autocheckpoint(db_, 0);
    if (sqlite3_open_v2(path.c_str(), &checkpoint_db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_NOMUTEX, nullptr) !=
        SQLITE_OK) {
      throw std::runtime_error(std::string("checkpoint connection: ") +
                               (checkpoint_db_ != nullptr ? sqlite3_errmsg(checkpoint_db_) : "cannot open"));
    }
    // NORMAL on the checkpointing connection: the WAL is synced before each
    // checkpoint, the database file after it.
    sqlite3_exec(checkpoint_db_, "PRAGMA synchronous=NORMAL", nullptr, nullptr, nullptr);
  } catch (const std::exception& e) {
    sqlite3_close(checkpoint_db_);
    checkpoint_db_ = nullptr;
    sqlite3_close(db_);
    db_ = nullptr;
    throw std::runtime_error("cannot use SQLite store " + path + ": " + e.what());
  }
  syncer_ = std::thread([this] { syncer_loop(); });
}

SqliteStore::~SqliteStore() {
  {
    std::lock_guard<std::mutex> lock(syncer_mutex_);
    syncer_stop_ = true;
  }
  syncer_cv_.notify_all();
  if (syncer_.joinable()) syncer_.join();
  if (checkpoint_db_ != nullptr) sqlite3_close(checkpoint_db_);
  // The last connection to close checkpoints the WAL and syncs the file.
  if (db_ != nullptr) sqlite3_close(db_);
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

void SqliteStore::syncer_loop() {
  std::uint64_t synced = 0;
  std::unique_lock<std::mutex> lock(syncer_mutex_);
  while (!syncer_stop_) {
    syncer_cv_.wait_for(lock, std::chrono::milliseconds(options_.sync_interval_ms), [&] { return syncer_stop_; });
    lock.unlock();
    std::uint64_t commits = 0;
    {
      // Counted under the store's lock before each write, so every write
      // counted here has committed.
      std::lock_guard<std::mutex> store_lock(mutex_);
      commits = commits_.load();
    }
    if (commits == synced) {
      lock.lock();
      continue;
    }
    // PASSIVE: copies what no reader still needs, never waits for or blocks
    // the request connection. Retried next period when it could not finish.
    int wal_frames = 0;
    int copied = 0;
    const int rc =
        sqlite3_wal_checkpoint_v2(checkpoint_db_, nullptr, SQLITE_CHECKPOINT_PASSIVE, &wal_frames, &copied);
    if (rc == SQLITE_OK && wal_frames > 0 && copied >= wal_frames) {
      // The first write after a complete checkpoint rewinds the WAL and
      // syncs its header: done here, so no request pays that fsync.
      const std::string mark = "INSERT INTO wal_syncs (id, synced_at) VALUES (1, " + std::to_string(now_ms()) +
                               ") ON CONFLICT(id) DO UPDATE SET synced_at = excluded.synced_at";
      sqlite3_exec(checkpoint_db_, mark.c_str(), nullptr, nullptr, nullptr);
    }
    lock.lock();
    if (rc == SQLITE_OK && copied >= wal_frames) synced = commits;
  }
}

void SqliteStore::exec(const char* sql) {
  char* message = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &message) != SQLITE_OK) {
    std::string text = message != nullptr ? message : "unknown error";
    sqlite3_free(message);
    throw std::runtime_error(text);
  }
}

void SqliteStore::migrate() {
  std::int64_t version = 0;
  {
    Statement s(db_, "PRAGMA user_version");
    if (s.step()) version = s.int64(0);
  }
  const std::int64_t latest = static_cast<std::int64_t>(sizeof(kMigrations) / sizeof(kMigrations[0]));
  if (version > latest) {
    throw std::runtime_error("schema version " + std::to_string(version) + " is newer than this program (" +
                             std::to_string(latest) + ")");
  }
  for (std::int64_t v = version; v < latest; ++v) {
    Transaction tx(db_);
    exec(kMigrations[v]);
    exec(("PRAGMA user_version=" + std::to_string(v + 1)).c_str());
    tx.commit();
  }
}

bool SqliteStore::ping() {
  std::lock_guard<std::mutex> lock(mutex_);
  try {
    Statement s(db_, "SELECT 1");
    if (!s.step()) return false;
    if (!g_write_failed) return true;
    // A write failed: ready again only when a write to the file succeeds
    // (a row rewritten with a fresh value, so a page and a WAL frame are written).
    Transaction tx(db_);
    Statement probe(db_,
                    "INSERT INTO wal_syncs (id, synced_at) VALUES (1, ?) "
                    "ON CONFLICT(id) DO UPDATE SET synced_at = excluded.synced_at");
    probe.bind(1, static_cast<std::int64_t>(now_ms()));
    probe.step();
    tx.commit();
    g_write_failed = false;
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

void SqliteStore::set_durable(bool durable) {
  commits_.fetch_add(1);
  durable = durable && options_.full_sync;
  if (durable == durable_sync_) return;
  exec(durable ? "PRAGMA synchronous=FULL" : "PRAGMA synchronous=NORMAL");
  durable_sync_ = durable;
}

AdmitResult SqliteStore::create_job(const NewJob& job, int max_queued, int max_owner_active) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(true);
  Transaction tx(db_);
  if (!job.idempotency_key.empty()) {
    Statement s(db_, "SELECT 1 FROM jobs WHERE owner = ?1 AND idempotency_key = ?2");
    s.bind(1, job.owner).bind(2, job.idempotency_key);
    if (s.step()) return AdmitResult::kDuplicateKey;
  }
  {
    Statement s(db_, "SELECT COUNT(*) FROM jobs WHERE state = 'queued'");
    s.step();
    if (s.int64(0) >= max_queued) return AdmitResult::kQueueFull;
  }
  {
    Statement s(db_, "SELECT COUNT(*) FROM jobs WHERE owner = ?1 AND state IN ('queued', 'running')");
    s.bind(1, job.owner);
    s.step();
    if (s.int64(0) >= max_owner_active) return AdmitResult::kOwnerLimit;
  }
  {
    Statement s(db_,
                "INSERT INTO jobs (id, owner, state, request_id, idempotency_key, body_sha256, created_at, timeout_s) "
                "VALUES (?1, ?2, 'queued', ?3, ?4, ?5, ?6, ?7)");
    s.bind(1, job.id).bind(2, job.owner).bind(3, job.request_id).bind_optional(4, job.idempotency_key);
    s.bind(5, job.body_sha256).bind(6, job.created_at).bind(7, job.timeout_s);
    if (!s.step_unless_constraint()) return AdmitResult::kDuplicateKey;
  }
  {
    Statement s(db_, "INSERT INTO job_specs (job_id, spec) VALUES (?1, ?2)");
    s.bind(1, job.id).bind_large(2, job.spec);
    s.step();
  }
  for (const auto& payload : job.payloads) {
    Statement s(db_, "INSERT INTO job_payloads (job_id, pointer, body) VALUES (?1, ?2, zeroblob(?3))");
    s.bind(1, job.id).bind(2, payload.pointer).bind(3, static_cast<std::int64_t>(payload.text.size()));
    s.step();
    write_blob(db_, "job_payloads", "body", sqlite3_last_insert_rowid(db_), payload.text);
  }
  tx.commit();
  return AdmitResult::kCreated;
}

std::optional<JobRecord> SqliteStore::get_job(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, (std::string("SELECT ") + kJobColumns + " FROM jobs WHERE id = ?1").c_str());
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  return read_job(s);
}

std::optional<std::string> SqliteStore::get_spec(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, "SELECT spec FROM job_specs WHERE job_id = ?1");
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  return s.text(0);
}

std::vector<SpecPayload> SqliteStore::get_spec_payloads(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, "SELECT pointer, body FROM job_payloads WHERE job_id = ?1 ORDER BY pointer");
  s.bind(1, id);
  std::vector<SpecPayload> payloads;
  while (s.step()) payloads.push_back({s.text(0), s.blob(1)});
  return payloads;
}

std::optional<JobRecord> SqliteStore::find_by_idempotency_key(const std::string& owner, const std::string& key) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, (std::string("SELECT ") + kJobColumns + " FROM jobs WHERE owner = ?1 AND idempotency_key = ?2").c_str());
  s.bind(1, owner).bind(2, key);
  if (!s.step()) return std::nullopt;
  return read_job(s);
}

ListPage SqliteStore::list_jobs(const ListQuery& query) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::string sql = std::string("SELECT ") + kJobColumns + " FROM jobs WHERE seq < ?1";
  if (!query.all_owners) sql += " AND owner = ?2";
  if (query.state) sql += " AND state = ?3";
  sql += " ORDER BY seq DESC LIMIT ?4";
  Statement s(db_, sql.c_str());
  s.bind(1, query.before_seq.value_or(INT64_MAX));
  if (!query.all_owners) s.bind(2, query.owner);
  if (query.state) s.bind(3, std::string(to_string(*query.state)));
  s.bind(4, static_cast<std::int64_t>(query.page_size) + 1);
  ListPage page;
  while (s.step()) page.jobs.push_back(read_job(s));
  if (page.jobs.size() > static_cast<std::size_t>(query.page_size)) {
    page.jobs.pop_back();
    page.next_before_seq = page.jobs.back().seq;
  }
  return page;
}

std::map<JobState, std::int64_t> SqliteStore::count_by_state() {
  std::lock_guard<std::mutex> lock(mutex_);
  std::map<JobState, std::int64_t> counts;
  for (JobState st : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded, JobState::kFailed,
                      JobState::kCancelled}) {
    counts[st] = 0;
  }
  Statement s(db_, "SELECT state, COUNT(*) FROM jobs GROUP BY state");
  while (s.step()) {
    if (auto st = job_state_from_string(s.text(0))) counts[*st] = s.int64(1);
  }
  return counts;
}

std::optional<JobRecord> SqliteStore::claim_next(const Lease& lease, std::int64_t now) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(false);
  Transaction tx(db_);
  std::string id;
  {
    Statement s(db_, "SELECT id FROM jobs WHERE state = 'queued' ORDER BY seq LIMIT 1");
    if (!s.step()) return std::nullopt;
    id = s.text(0);
  }
  {
    Statement s(db_,
                "UPDATE jobs SET state = 'running', started_at = ?2, progress = 0, lease_owner = ?3, "
                "lease_token = ?4, lease_expires_at = ?5 WHERE id = ?1 AND state = 'queued'");
    s.bind(1, id).bind(2, now).bind(3, lease.owner).bind(4, lease.token).bind(5, lease.expires_at);
    s.step();
  }
  std::optional<JobRecord> job;
  {
    Statement s(db_, (std::string("SELECT ") + kJobColumns + " FROM jobs WHERE id = ?1").c_str());
    s.bind(1, id);
    if (s.step()) job = read_job(s);
  }
  tx.commit();
  return job;
}

bool SqliteStore::heartbeat(const std::string& job_id, const std::string& lease_token, std::int64_t new_expiry,
                            bool* cancel_requested) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(false);
  Statement s(db_,
              "UPDATE jobs SET lease_expires_at = ?3 WHERE id = ?1 AND state = 'running' AND lease_token = ?2 "
              "RETURNING cancel_requested");
  s.bind(1, job_id).bind(2, lease_token).bind(3, new_expiry);
  if (!s.step()) return false;
  if (cancel_requested != nullptr) *cancel_requested = s.int64(0) != 0;
  while (s.step()) {
  }
  return true;
}

void SqliteStore::set_progress(const std::string& job_id, const std::string& lease_token, double progress) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(false);
  Statement s(db_, "UPDATE jobs SET progress = ?3 WHERE id = ?1 AND state = 'running' AND lease_token = ?2");
  s.bind(1, job_id).bind(2, lease_token).bind(3, progress);
  s.step();
}

bool SqliteStore::finish_job(const std::string& job_id, const std::string& lease_token, const std::string& result,
                             std::int64_t now) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(true);
  Transaction tx(db_);
  {
    Statement s(db_,
                "UPDATE jobs SET state = 'succeeded', finished_at = ?3, progress = 1, error = NULL, lease_owner = NULL, "
                "lease_token = NULL, lease_expires_at = NULL WHERE id = ?1 AND state = 'running' AND lease_token = ?2");
    s.bind(1, job_id).bind(2, lease_token).bind(3, now);
    s.step();
    if (sqlite3_changes(db_) != 1) return false;
  }
  {
    // A result is written once per job: a re-run after a lost lease cannot add a second one.
    Statement s(db_, "INSERT INTO results (job_id, result, created_at) VALUES (?1, ?2, ?3) ON CONFLICT(job_id) DO NOTHING");
    s.bind(1, job_id).bind_large(2, result).bind(3, now);
    s.step();
  }
  tx.commit();
  return true;
}

bool SqliteStore::fail_job(const std::string& job_id, const std::string& lease_token, JobState final_state,
                           const std::string& problem, std::int64_t now) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(true);
  Statement s(db_,
              "UPDATE jobs SET state = ?3, finished_at = ?4, error = ?5, lease_owner = NULL, lease_token = NULL, "
              "lease_expires_at = NULL WHERE id = ?1 AND state = 'running' AND lease_token = ?2");
  s.bind(1, job_id).bind(2, lease_token).bind(3, std::string(to_string(final_state))).bind(4, now).bind(5, problem);
  s.step();
  return sqlite3_changes(db_) == 1;
}

bool SqliteStore::release_job(const std::string& job_id, const std::string& lease_token) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(false);
  Statement s(db_,
              "UPDATE jobs SET state = 'queued', attempt = attempt + 1, progress = 0, started_at = NULL, lease_owner = NULL, "
              "lease_token = NULL, lease_expires_at = NULL WHERE id = ?1 AND state = 'running' AND lease_token = ?2");
  s.bind(1, job_id).bind(2, lease_token);
  s.step();
  return sqlite3_changes(db_) == 1;
}

std::optional<JobState> SqliteStore::request_cancel(const std::string& job_id, const std::string& problem,
                                                    std::int64_t now) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(true);
  Transaction tx(db_);
  JobState state;
  {
    Statement s(db_, "SELECT state FROM jobs WHERE id = ?1");
    s.bind(1, job_id);
    if (!s.step()) return std::nullopt;
    state = job_state_from_string(s.text(0)).value_or(JobState::kFailed);
  }
  if (state == JobState::kQueued) {
    Statement s(db_, "UPDATE jobs SET state = 'cancelled', cancel_requested = 1, finished_at = ?2, error = ?3 WHERE id = ?1");
    s.bind(1, job_id).bind(2, now).bind(3, problem);
    s.step();
    state = JobState::kCancelled;
  } else if (state == JobState::kRunning) {
    Statement s(db_, "UPDATE jobs SET cancel_requested = 1 WHERE id = ?1");
    s.bind(1, job_id);
    s.step();
  }
  tx.commit();
  return state;
}

std::optional<std::string> SqliteStore::get_result(const std::string& job_id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, "SELECT result FROM results WHERE job_id = ?1");
  s.bind(1, job_id);
  if (!s.step()) return std::nullopt;
  return s.text(0);
}

std::vector<std::string> SqliteStore::requeue_abandoned(std::int64_t now, bool all_running) {
  std::lock_guard<std::mutex> lock(mutex_);
  // Durable: it may end queued jobs `cancelled`.
  set_durable(true);
  Transaction tx(db_);
  std::vector<std::string> ids;
  Statement s(db_,
              "UPDATE jobs SET state = 'queued', attempt = attempt + 1, progress = 0, started_at = NULL, lease_owner = NULL, "
              "lease_token = NULL, lease_expires_at = NULL "
              "WHERE state = 'running' AND (?1 OR lease_expires_at IS NULL OR lease_expires_at < ?2) RETURNING id");
  s.bind(1, static_cast<std::int64_t>(all_running ? 1 : 0)).bind(2, now);
  while (s.step()) ids.push_back(s.text(0));
  // A job cancelled while its worker was gone ends cancelled instead of running again.
  Statement c(db_,
              "UPDATE jobs SET state = 'cancelled', finished_at = ?1, "
              "error = COALESCE(error, '{\"type\":\"urn:loopid:problem:cancelled\",\"title\":\"Job cancelled\",\"status\":409}') "
              "WHERE state = 'queued' AND cancel_requested = 1");
  c.bind(1, now);
  c.step();
  tx.commit();
  return ids;
}

DatasetRecord SqliteStore::put_dataset(const DatasetRecord& dataset, bool* created) {
  std::lock_guard<std::mutex> lock(mutex_);
  set_durable(true);
  Transaction tx(db_);
  {
    Statement s(db_, "SELECT id, owner, sha256, content_type, meta, created_at FROM datasets WHERE owner = ?1 AND sha256 = ?2");
    s.bind(1, dataset.owner).bind(2, dataset.sha256);
    if (s.step()) {
      DatasetRecord existing;
      existing.id = s.text(0);
      existing.owner = s.text(1);
      existing.sha256 = s.text(2);
      existing.content_type = s.text(3);
      existing.meta = s.text(4);
      existing.created_at = s.int64(5);
      if (created != nullptr) *created = false;
      return existing;
    }
  }
  {
    Statement s(db_,
                "INSERT INTO datasets (id, owner, sha256, content_type, body, meta, created_at) "
                "VALUES (?1, ?2, ?3, ?4, zeroblob(?5), ?6, ?7)");
    s.bind(1, dataset.id).bind(2, dataset.owner).bind(3, dataset.sha256).bind(4, dataset.content_type);
    s.bind(5, static_cast<std::int64_t>(dataset.body.size())).bind(6, dataset.meta).bind(7, dataset.created_at);
    s.step();
    write_blob(db_, "datasets", "body", sqlite3_last_insert_rowid(db_), dataset.body);
  }
  tx.commit();
  if (created != nullptr) *created = true;
  return dataset;
}

std::optional<DatasetRecord> SqliteStore::get_dataset(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Statement s(db_, "SELECT id, owner, sha256, content_type, body, meta, created_at FROM datasets WHERE id = ?1");
  s.bind(1, id);
  if (!s.step()) return std::nullopt;
  DatasetRecord d;
  d.id = s.text(0);
  d.owner = s.text(1);
  d.sha256 = s.text(2);
  d.content_type = s.text(3);
  d.body = s.blob(4);
  d.meta = s.text(5);
  d.created_at = s.int64(6);
  return d;
}

std::unique_ptr<JobStore> open_store(const std::string& url, const StoreOptions& options) {
  std::string path;
  if (url.rfind("sqlite://", 0) == 0) {
    path = url.substr(9);
  } else if (url.rfind("sqlite:", 0) == 0) {
    path = url.substr(7);
  } else if (url.rfind("postgresql://", 0) == 0 || url.rfind("postgres://", 0) == 0) {
    return std::make_unique<PgStore>(url, options);
  } else {
    throw std::runtime_error("unsupported store URL '" + url + "' (expected sqlite:PATH or postgresql://...)");
  }
  if (path.empty()) throw std::runtime_error("store URL '" + url + "' has no file path (expected sqlite:PATH)");
  return std::make_unique<SqliteStore>(path, options);
}

}  // namespace loopid::server
