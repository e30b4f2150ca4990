// PgStore semantics on a real PostgreSQL (the cluster of the ctest fixture
// `pg.start`, URL in $LOOPID_TEST_PG_DIR/url): two stores opened at once
// on an empty database migrate once; admission limits; one job per
// idempotency key under concurrent submissions; concurrent claims never
// hand out a job twice (SKIP LOCKED); leases on the database clock guard
// every state change and expire; one result per job; payloads and datasets
// byte for byte; NOTIFY wakes a subscriber of another store.

#include <libpq-fe.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <mutex>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "server/pg_store.hpp"
#include "server/util.hpp"
#include "tests/service/store_checks.hpp"

using namespace loopid::server;

namespace {

using store_checks::failures;

NewJob job(const std::string& id, const std::string& owner = "", const std::string& key = "") {
  return store_checks::job(id, owner, key, now_ms());
}

/// Runs one statement on `url`; throws with the server's message.
void run_sql(const std::string& url, const std::string& sql) {
  PGconn* c = PQconnectdb(url.c_str());
  PGresult* r = PQexec(c, sql.c_str());
  const bool ok = PQresultStatus(r) == PGRES_COMMAND_OK || PQresultStatus(r) == PGRES_TUPLES_OK;
  const std::string why = PQerrorMessage(c);
  PQclear(r);
  PQfinish(c);
  if (!ok) throw std::runtime_error(sql + ": " + why);
}

long count_sql(const std::string& url, const std::string& sql) {
  PGconn* c = PQconnectdb(url.c_str());
  PGresult* r = PQexec(c, sql.c_str());
  const long n = PQresultStatus(r) == PGRES_TUPLES_OK ? std::strtol(PQgetvalue(r, 0, 0), nullptr, 10) : -1;
  PQclear(r);
  PQfinish(c);
  return n;
}

std::string base_url() {
  const char* dir = std::getenv("LOOPID_TEST_PG_DIR");
  if (dir == nullptr) throw std::runtime_error("LOOPID_TEST_PG_DIR is not set (run through ctest: fixture pg)");
  std::ifstream f(std::string(dir) + "/url");
  std::string url;
  std::getline(f, url);
  if (url.empty()) throw std::runtime_error(std::string("no URL in ") + dir + "/url");
  return url;
}

}  // namespace

int main() {
  const std::string base = base_url();
  const std::string name = "store_test_" + std::to_string(::getpid());
  run_sql(base, "CREATE DATABASE " + name);
  const std::string url = base.substr(0, base.rfind('/') + 1) + name;
  StoreOptions options;
  options.pool_size = 8;
  {
    // Two replicas start at once on the empty database: one migrates.
    std::unique_ptr<PgStore> a, b;
    std::thread ta([&] { a = std::make_unique<PgStore>(url, options); });
    std::thread tb([&] { b = std::make_unique<PgStore>(url, options); });
    ta.join();
    tb.join();
    CHECK(count_sql(url, "SELECT count(*) FROM loopid_schema") == 1);
    CHECK(count_sql(url, "SELECT count(DISTINCT applied_by) FROM loopid_schema") == 1);
    CHECK(a->ping() && b->ping() && !a->exclusive());

    // b's subscriber hears what a does.
    std::mutex m;
    std::condition_variable cv;
    int queued = 0, ended = 0;
    std::string last_ended, last_queued;
    b->subscribe([&](StoreEvent e, const std::string& id) {
      std::lock_guard<std::mutex> lock(m);
      (e == StoreEvent::kJobQueued ? queued : ended) += 1;
      (e == StoreEvent::kJobEnded ? last_ended : last_queued) = id;
      cv.notify_all();
    });
    // Heard the event of job `id` (the listener's start-up events name none).
    auto heard = [&](const std::string* last, const std::string& id) {
      std::unique_lock<std::mutex> lock(m);
      return cv.wait_for(lock, std::chrono::seconds(10), [&] { return *last == id; });
    };

    // Admission limits and idempotency keys (per owner).
    CHECK(a->create_job(job("j1", "alice", "k1"), 3, 10) == AdmitResult::kCreated);
    CHECK(heard(&last_queued, "j1"));
    CHECK(a->create_job(job("j2", "alice"), 3, 10) == AdmitResult::kCreated);
    CHECK(b->create_job(job("j3", "bob"), 3, 10) == AdmitResult::kCreated);
    CHECK(b->create_job(job("j4", "bob"), 3, 10) == AdmitResult::kQueueFull);
    CHECK(a->create_job(job("j4", "alice"), 10, 2) == AdmitResult::kOwnerLimit);
    CHECK(b->create_job(job("j5", "alice", "k1"), 10, 10) == AdmitResult::kDuplicateKey);
    CHECK(b->find_by_idempotency_key("alice", "k1")->id == "j1");

    // The same key sent to both stores by 16 threads at once: one job.
    std::atomic<int> created{0}, duplicate{0};
    std::vector<std::thread> ts;
    for (int i = 0; i < 16; ++i)
      ts.emplace_back([&, i] {
        const AdmitResult r = (i % 2 ? *a : *b).create_job(job("k_" + std::to_string(i), "carol", "same"), 100, 100);
        (r == AdmitResult::kCreated ? created : duplicate) += 1;
      });
    for (auto& t : ts) t.join();
    CHECK(created == 1 && duplicate == 15);
    CHECK(count_sql(url, "SELECT count(*) FROM jobs WHERE owner = 'carol'") == 1);

    // Concurrent claims from both stores: every queued job once.
    for (int i = 0; i < 40; ++i) CHECK(a->create_job(job("c" + std::to_string(i), "dave"), 1000, 1000) == AdmitResult::kCreated);
    std::mutex got_mutex;
    std::multiset<std::string> got;
    ts.clear();
    for (int w = 0; w < 8; ++w)
      ts.emplace_back([&, w] {
        for (;;) {
          const std::int64_t now = now_ms();
          auto j = (w % 2 ? *a : *b).claim_next(Lease{"w" + std::to_string(w), random_hex(8), now + 60000}, now);
          if (!j) return;
          std::lock_guard<std::mutex> lock(got_mutex);
          got.insert(j->id);
        }
      });
    for (auto& t : ts) t.join();
    CHECK(got.size() == 44);  // j1, j2, j3, the carol job and 40
    CHECK(std::set<std::string>(got.begin(), got.end()).size() == got.size());
    CHECK(count_sql(url, "SELECT count(*) FROM jobs WHERE state = 'running' AND lease_expires_at > loopid_now_ms() + 50000") == 44);

    // Leases on the database clock: a short one expires and the rescuer of
    // the other store re-queues it with attempt 2; the old token is dead.
    CHECK(a->create_job(job("L1"), 1000, 1000) == AdmitResult::kCreated);
    std::int64_t now = now_ms();
    // 2 s: "not yet expired" must hold through three round trips on a loaded machine.
    auto l = a->claim_next(Lease{"nodeA/w0", "tokA", now + 2000}, now);
    CHECK(l && l->id == "L1" && l->attempt == 1);
    bool cancel = true;
    CHECK(a->heartbeat("L1", "tokA", now_ms() + 2000, &cancel) && !cancel);
    CHECK(!a->heartbeat("L1", "wrong", now_ms() + 2000, &cancel));
    CHECK(b->requeue_abandoned(now_ms(), false).empty());  // not yet expired
    std::this_thread::sleep_for(std::chrono::milliseconds(2500));
    const auto ids = b->requeue_abandoned(now_ms(), false);
    CHECK(ids.size() == 1 && ids[0] == "L1");
    CHECK(a->get_job("L1")->state == JobState::kQueued && a->get_job("L1")->attempt == 2);
    CHECK(!a->finish_job("L1", "tokA", "{\"stale\":1}", now_ms()));
    CHECK(!a->fail_job("L1", "tokA", JobState::kFailed, "{}", now_ms()));
    now = now_ms();
    auto l2 = b->claim_next(Lease{"nodeB/w0", "tokB", now + 60000}, now);
    CHECK(l2 && l2->id == "L1" && l2->attempt == 2);
    b->set_progress("L1", "tokB", 0.5);
    CHECK(a->get_job("L1")->progress == 0.5);
    CHECK(b->finish_job("L1", "tokB", "{\"ok\":1}", now_ms()));
    CHECK(heard(&last_ended, "L1"));
    CHECK(!b->finish_job("L1", "tokB", "{\"ok\":2}", now_ms()));
    CHECK(a->get_result("L1").value_or("") == "{\"ok\":1}");
    CHECK(count_sql(url, "SELECT count(*) FROM results WHERE job_id = 'L1'") == 1);
    const auto done = a->get_job("L1");
    CHECK(done->state == JobState::kSucceeded && done->lease_token.empty() && done->finished_at.has_value());

    // Cancel: queued at once; running flagged for the heartbeat.
    CHECK(a->create_job(job("X1"), 1000, 1000) == AdmitResult::kCreated);
    CHECK(b->request_cancel("X1", "{\"title\":\"Job cancelled\"}", now_ms()) == JobState::kCancelled);
    CHECK(a->request_cancel("j1", "{}", now_ms()) == JobState::kRunning);
    CHECK(!a->request_cancel("nope", "{}", now_ms()));

    // Listing and counts.
    ListQuery q;
    q.owner = "alice";
    auto page = a->list_jobs(q);
    CHECK(page.jobs.size() == 2 && page.jobs[0].id == "j2" && page.jobs[1].id == "j1");
    q.page_size = 1;
    page = a->list_jobs(q);
    CHECK(page.jobs.size() == 1 && page.next_before_seq.has_value());
    auto counts = b->count_by_state();
    CHECK(counts[JobState::kSucceeded] == 1 && counts[JobState::kCancelled] == 1);

    // Payloads and datasets, byte for byte (NUL included).
    NewJob big = job("P1");
    big.spec = "{\"dataset\":{\"csv\":null}}";
    big.payloads = {{"/dataset/csv", std::string("t,u1,y1\n0,1,\"2\"\n\0\\", 19) + std::string(5000, 'x')},
                    {"/validation/dataset/csv", std::string(7000, 'v')},
                    {"/z", std::string()}};
    CHECK(a->create_job(big, 1000, 1000) == AdmitResult::kCreated);
    const auto payloads = b->get_spec_payloads("P1");
    CHECK(payloads.size() == 3);
    for (const auto& want : big.payloads) {
      bool found = false;
      for (const auto& got : payloads) found = found || (got.pointer == want.pointer && got.text == want.text);
      CHECK(found);
    }
    // A rejected admission keeps nothing of the job (its inserts are undone).
    CHECK(a->create_job(job("R1", "erin"), 0, 1000) == AdmitResult::kQueueFull);
    CHECK(!a->get_job("R1").has_value());
    CHECK(count_sql(url, "SELECT count(*) FROM job_specs WHERE job_id = 'R1'") == 0);
    CHECK(b->get_spec("P1").value_or("") == big.spec);
    DatasetRecord d;
    d.id = "ds_1";
    d.owner = "alice";
    d.sha256 = "abc";
    d.content_type = "text/csv";
    d.body = std::string("t,u1,y1\n0,1,2\n\0binary-safe", 26);
    d.meta = "{}";
    bool was_created = false;
    CHECK(a->put_dataset(d, &was_created).id == "ds_1" && was_created);
    d.id = "ds_other";
    CHECK(b->put_dataset(d, &was_created).id == "ds_1" && !was_created);
    CHECK(b->get_dataset("ds_1")->body == std::string("t,u1,y1\n0,1,2\n\0binary-safe", 26));
    b->subscribe(nullptr);
  }
  {
    // Reopen: nothing migrates again.
    PgStore again(url, options);
    CHECK(count_sql(url, "SELECT count(*) FROM loopid_schema") == 1);
    CHECK(again.get_result("L1").has_value());
  }
  bool refused = false;
  try {
    PgStore bad(base.substr(0, base.rfind('/') + 1) + "no_such_database_here", options);
  } catch (const std::runtime_error& e) {
    refused = std::string(e.what()).find("cannot connect to PostgreSQL") != std::string::npos;
  }
  CHECK(refused);
  run_sql(base, "DROP DATABASE " + name + " WITH (FORCE)");
  if (failures == 0) std::printf("all PostgreSQL store checks passed\n");
  return failures == 0 ? 0 : 1;
}
