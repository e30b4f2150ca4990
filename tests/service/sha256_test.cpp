// Known-answer tests of the server's SHA-256 (FIPS 180-4 examples and
// NIST CAVP byte-oriented vectors), the constant-time compare, and the
// encodings used for page tokens.

#include <cstdio>
#include <string>
#include <vector>

#include "server/sha256.hpp"
#include "server/util.hpp"

namespace {

int failures = 0;

void expect_eq(const std::string& what, const std::string& got, const std::string& want) {
  if (got != want) {
    std::printf("FAIL %s\n  got  %s\n  want %s\n", what.c_str(), got.c_str(), want.c_str());
    ++failures;
  }
}

void expect(const std::string& what, bool ok) {
  if (!ok) {
    std::printf("FAIL %s\n", what.c_str());
    ++failures;
  }
}

}  // namespace

int main() {
  using loopid::server::sha256_hex;
  // FIPS 180-4 / 180-2 appendix examples.
  expect_eq("empty", sha256_hex(""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  expect_eq("abc", sha256_hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  expect_eq("448-bit", sha256_hex("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  expect_eq("896-bit",
            sha256_hex("abcdefghbcdefghicdefghijdefghijkefghijklfghijklmghijklmnhijklmnoijklmnopjklmnopqklmnopqrlmnopqrs"
                       "mnopqrstnopqrstu"),
            "cf5b16a778af8380036ce59e7b0492370b249b11e8f07a51afac45037afee9d1");
  expect_eq("million a", sha256_hex(std::string(1000000, 'a')),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
  // Padding edges: 55, 56, 63, 64 bytes.
  expect_eq("55 bytes", sha256_hex(std::string(55, 'a')), "9f4390f8d30c2dd92ec9f095b65e2b9ae9b0a925a5258e241c9f1e910f734318");
  expect_eq("56 bytes", sha256_hex(std::string(56, 'a')), "b35439a4ac6f0948b6d6f9e3c6af0f5f590ce20f1bde7090ef7970686ec6738a");
  expect_eq("64 bytes", sha256_hex(std::string(64, 'a')), "ffe054fe7ae0cb6dc65c3af9b61d5209f439851db43d0ba5997337df154668eb");
  // NIST CAVP SHA256ShortMsg, Len = 8: Msg = d3.
  expect_eq("cavp d3", sha256_hex(std::string(1, '\xd3')), "28969cdfa74a12c82f3bad960b0b000aca2ac329deea5c2328ebc6f2ba9802c1");
  // Incremental updates in odd-sized pieces give the same digest.
  {
    const std::string text(1000, 'x');
    loopid::server::Sha256 h;
    for (std::size_t i = 0; i < text.size(); i += 7) h.update(text.substr(i, 7));
    const auto d = h.finish();
    expect_eq("incremental", loopid::server::to_hex(d.data(), d.size()), sha256_hex(text));
    // The object resets after finish.
    h.update("abc");
    const auto d2 = h.finish();
    expect_eq("reuse", loopid::server::to_hex(d2.data(), d2.size()),
              "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  }
  expect("equal", loopid::server::constant_time_equal("abcdef", "abcdef"));
  expect("differ", !loopid::server::constant_time_equal("abcdef", "abcdeg"));
  expect("length", !loopid::server::constant_time_equal("abc", "abcd"));
  for (const std::string& s : std::vector<std::string>{"", "a", "ab", "abc", "v1:12345", std::string("\0\xff\x10", 3)}) {
    const auto round = loopid::server::base64url_decode(loopid::server::base64url_encode(s));
    expect("base64url round trip of " + loopid::server::base64url_encode(s), round && *round == s);
  }
  expect("base64url rejects", !loopid::server::base64url_decode("!!!"));
  expect_eq("rfc3339", loopid::server::rfc3339(1700000000123), "2023-11-14T22:13:20.123Z");
  // Store URLs in logs carry no password.
  using loopid::server::redact_store_url;
  expect_eq("redact user:password", redact_store_url("postgresql://loopid:s3cr@t@db:5432/loopid"),
            "postgresql://loopid:***@db:5432/loopid");
  expect_eq("redact query", redact_store_url("postgresql://db/loopid?sslmode=require&password=x&user=u"),
            "postgresql://db/loopid?sslmode=require&password=***&user=u");
  expect_eq("redact key=value", redact_store_url("host=db password=abc dbname=loopid"),
            "host=db password=*** dbname=loopid");
  expect_eq("no password", redact_store_url("postgresql://loopid@127.0.0.1:5432/loopid"),
            "postgresql://loopid@127.0.0.1:5432/loopid");
  expect_eq("sqlite", redact_store_url("sqlite:./loopid-data/loopid.db"), "sqlite:./loopid-data/loopid.db");
  if (failures == 0) std::printf("all server unit checks passed\n");
  return failures == 0 ? 0 : 1;
}
