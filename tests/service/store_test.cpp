// SqliteStore semantics on a real SQLite file: leases guard every state
// change of a running job, a result is stored once, abandoned jobs are
// re-queued with attempt + 1, admission limits, idempotency keys,
// pagination, datasets, persistence across reopen, the exclusive lock; a
// spec's long strings stored apart (payloads) and put back where they were.

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <stdexcept>
#include <string>

#include "server/jobs.hpp"
#include "server/sqlite_store.hpp"
#include "tests/service/store_checks.hpp"

using namespace loopid::server;

namespace {

using store_checks::failures;
using store_checks::job;

Lease lease(const std::string& token, std::int64_t expires) { return Lease{"node/w0", token, expires}; }

}  // namespace

int main() {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("loopid-store-test-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const std::string path = (dir / "sub" / "loopid.db").string();
  {
    SqliteStore store(path);  // creates the directory
    CHECK(store.ping());
    CHECK(store.exclusive());

    // A second process (here: a second store object) cannot open the same file.
    bool refused = false;
    try {
      SqliteStore second(path);
    } catch (const std::runtime_error& e) {
      refused = std::string(e.what()).find("in use") != std::string::npos;
    }
    CHECK(refused);

    // Admission limits: queue bound, per-owner bound, idempotency key.
    CHECK(store.create_job(job("j1", "alice", "k1"), 3, 10) == AdmitResult::kCreated);
    CHECK(store.create_job(job("j2", "alice"), 3, 10) == AdmitResult::kCreated);
    CHECK(store.create_job(job("j3", "bob"), 3, 10) == AdmitResult::kCreated);
    CHECK(store.create_job(job("j4", "bob"), 3, 10) == AdmitResult::kQueueFull);
    CHECK(store.create_job(job("j4", "alice"), 10, 2) == AdmitResult::kOwnerLimit);
    CHECK(store.create_job(job("j5", "alice", "k1"), 10, 10) == AdmitResult::kDuplicateKey);
    CHECK(store.create_job(job("j5", "bob", "k1"), 10, 10) == AdmitResult::kCreated);  // keys are per owner
    CHECK(!store.get_job("j4"));
    CHECK(store.find_by_idempotency_key("alice", "k1")->id == "j1");
    CHECK(store.get_spec("j1").value_or("") == "{\"dataset\": {}}");

    // FIFO claim under a lease.
    auto claimed = store.claim_next(lease("t1", 5000), 2000);
    CHECK(claimed && claimed->id == "j1" && claimed->state == JobState::kRunning && claimed->attempt == 1);
    CHECK(claimed && claimed->started_at.value_or(0) == 2000);
    bool cancel = true;
    CHECK(store.heartbeat("j1", "t1", 9000, &cancel) && !cancel);
    CHECK(!store.heartbeat("j1", "wrong", 9000, &cancel));

    // The lease expires (worker died): the reaper re-queues with attempt 2.
    auto ids = store.requeue_abandoned(10000, false);
    CHECK(ids.size() == 1 && ids[0] == "j1");
    CHECK(store.get_job("j1")->state == JobState::kQueued);
    CHECK(store.get_job("j1")->attempt == 2);
    CHECK(!store.get_job("j1")->started_at);  // the next attempt sets it again
    // The old worker comes back: nothing it does counts any more.
    CHECK(!store.finish_job("j1", "t1", "{\"stale\": true}", 10001));
    CHECK(!store.fail_job("j1", "t1", JobState::kFailed, "{}", 10001));
    CHECK(!store.heartbeat("j1", "t1", 20000, nullptr));

    // A new attempt finishes; a second finish (any token) is refused; one result.
    auto again = store.claim_next(lease("t2", 20000), 10002);
    CHECK(again && again->id == "j1" && again->attempt == 2);
    store.set_progress("j1", "t2", 0.5);
    CHECK(store.get_job("j1")->progress == 0.5);
    CHECK(store.finish_job("j1", "t2", "{\"ok\": 1}", 10003));
    CHECK(!store.finish_job("j1", "t2", "{\"ok\": 2}", 10004));
    CHECK(store.get_result("j1").value_or("") == "{\"ok\": 1}");
    CHECK(store.get_job("j1")->state == JobState::kSucceeded);
    CHECK(store.get_job("j1")->finished_at.value_or(0) == 10003);
    CHECK(store.get_job("j1")->lease_token.empty());

    // Cancel: queued ends at once; running is flagged (heartbeat reports it).
    CHECK(store.request_cancel("j2", "{\"title\":\"Job cancelled\"}", 11000) == JobState::kCancelled);
    CHECK(store.get_job("j2")->state == JobState::kCancelled);
    auto running = store.claim_next(lease("t3", 30000), 11001);
    CHECK(running && running->id == "j3");
    CHECK(store.request_cancel("j3", "{}", 11002) == JobState::kRunning);
    CHECK(store.heartbeat("j3", "t3", 30000, &cancel) && cancel);
    CHECK(store.fail_job("j3", "t3", JobState::kCancelled, "{\"title\":\"Job cancelled\"}", 11003));
    CHECK(store.request_cancel("j1", "{}", 11004) == JobState::kSucceeded);  // finished jobs stay
    CHECK(!store.request_cancel("nope", "{}", 11005));

    // Release (drain) re-queues with attempt + 1.
    auto j5 = store.claim_next(lease("t4", 40000), 12000);
    CHECK(j5 && j5->id == "j5");
    CHECK(store.release_job("j5", "t4"));
    CHECK(store.get_job("j5")->state == JobState::kQueued && store.get_job("j5")->attempt == 2);
    // Still running at "restart": requeue_abandoned(all) takes it regardless of expiry.
    CHECK(store.claim_next(lease("t5", 99999999), 12001));
    CHECK(store.requeue_abandoned(12002, true).size() == 1);
    CHECK(store.get_job("j5")->attempt == 3);

    // Listing: newest first, owner filter, state filter, pages.
    ListQuery q;
    q.all_owners = true;
    q.page_size = 2;
    auto page = store.list_jobs(q);
    CHECK(page.jobs.size() == 2 && page.jobs[0].id == "j5" && page.jobs[1].id == "j3");
    CHECK(page.next_before_seq.has_value());
    q.before_seq = page.next_before_seq;
    page = store.list_jobs(q);
    CHECK(page.jobs.size() == 2 && page.jobs[0].id == "j2" && page.jobs[1].id == "j1" && !page.next_before_seq);
    ListQuery mine;
    mine.owner = "alice";
    CHECK(store.list_jobs(mine).jobs.size() == 2);
    mine.state = JobState::kCancelled;
    page = store.list_jobs(mine);
    CHECK(page.jobs.size() == 1 && page.jobs[0].id == "j2");
    auto counts = store.count_by_state();
    CHECK(counts[JobState::kSucceeded] == 1 && counts[JobState::kCancelled] == 2 && counts[JobState::kQueued] == 1);

    // Datasets: one row per (owner, sha256).
    DatasetRecord d;
    d.id = "ds_1";
    d.owner = "alice";
    d.sha256 = "abc";
    d.content_type = "text/csv";
    d.body = std::string("t,u1,y1\n0,1,2\n\0binary-safe", 26);
    d.meta = "{}";
    bool created = false;
    CHECK(store.put_dataset(d, &created).id == "ds_1" && created);
    d.id = "ds_other";
    CHECK(store.put_dataset(d, &created).id == "ds_1" && !created);
    CHECK(store.get_dataset("ds_1")->body == std::string("t,u1,y1\n0,1,2\n\0binary-safe", 26));

    // A spec's long strings are stored apart, byte for byte.
    NewJob big = job("j9");
    big.spec = "{\"dataset\":{\"csv\":null}}";
    big.payloads = {{"/dataset/csv", std::string("t,u1,y1\n0,1,\"2\"\n\0\\", 19) + std::string(5000, 'x')}};
    CHECK(store.create_job(big, 100, 100) == AdmitResult::kCreated);
    const auto payloads = store.get_spec_payloads("j9");
    CHECK(payloads.size() == 1 && payloads[0].pointer == "/dataset/csv" && payloads[0].text == big.payloads[0].text);
    CHECK(store.get_spec_payloads("j1").empty());
  }
  {
    // Extraction and restoration of payloads; the digest tells splits apart.
    const std::string csv = "t,u1,y1\n" + std::string(5000, '1');
    nlohmann::json spec = {{"dataset", {{"csv", csv}}},
                           {"validation", {{"dataset", {{"csv", csv + "2"}}}}},
                           {"a/b~c", {std::string(5000, 'z'), "short"}},
                           {"method", "ocid"}};
    const nlohmann::json original = spec;
    auto payloads = extract_payloads(spec);
    CHECK(payloads.size() == 3);
    CHECK(spec["dataset"]["csv"].is_null() && spec["a/b~c"][0].is_null() && spec["a/b~c"][1] == "short");
    const std::string text = spec.dump();
    const std::string digest = spec_digest(text, payloads);
    CHECK(digest.size() == 64 && digest == spec_digest(text, payloads));
    auto moved = payloads;
    moved[0].text += "x";
    CHECK(spec_digest(text, moved) != digest);
    nlohmann::json reread = nlohmann::json::parse(text);
    restore_payloads(reread, payloads);
    CHECK(reread == original && payloads.empty());
  }
  {
    // Reopen (with fsync on every client-visible commit): everything is
    // still there; migrations do not run twice.
    StoreOptions full;
    full.full_sync = true;
    SqliteStore store(path, full);
    CHECK(store.get_spec_payloads("j9").size() == 1);
    CHECK(store.get_job("j1")->state == JobState::kSucceeded);
    CHECK(store.get_result("j1").value_or("") == "{\"ok\": 1}");
    CHECK(store.get_job("j5")->attempt == 3);
    CHECK(store.get_dataset("ds_1").has_value());
  }
  bool bad_url = false;
  try {
    open_store("mysql://nope");
  } catch (const std::runtime_error& e) {
    bad_url = std::string(e.what()).find("unsupported store URL") != std::string::npos;
  }
  CHECK(bad_url);
  fs::remove_all(dir);
  if (failures == 0) std::printf("all store checks passed\n");
  return failures == 0 ? 0 : 1;
}
