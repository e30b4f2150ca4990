#pragma once
// What the store tests (store_test.cpp, pg_store_test.cpp) share: a CHECK
// that counts failures and goes on, and a small job to submit.
#include <cstdint>
#include <cstdio>
#include <string>

#include "server/store.hpp"

namespace store_checks {

inline int failures = 0;

inline loopid::server::NewJob job(const std::string& id, const std::string& owner = "", const std::string& key = "",
                                  std::int64_t created_at = 1000) {
  loopid::server::NewJob j;
  j.id = id;
  j.owner = owner;
  j.spec = "{\"dataset\": {}}";
  j.request_id = "req_" + id;
  j.idempotency_key = key;
  j.body_sha256 = "hash-" + id;
  j.timeout_s = 60;
  j.created_at = created_at;
  return j;
}

}  // namespace store_checks

#define CHECK(cond)                                                  \
  do {                                                               \
    if (!(cond)) {                                                   \
      std::printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);    \
      ++store_checks::failures;                                      \
    }                                                                \
  } while (0)
