#pragma once
/// \file sha256.hpp
/// SHA-256 (FIPS 180-4). Used for content-addressed datasets, request body
/// hashes (idempotency) and hashed API keys.

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

struct evp_md_ctx_st;  // OpenSSL's EVP_MD_CTX

namespace loopid::server {

/// Incremental SHA-256 on OpenSSL's libcrypto (which uses the CPU's SHA
/// instructions where there are any: a 1 MB upload hashes in well under a
/// millisecond).
class Sha256 {
 public:
  using Digest = std::array<std::uint8_t, 32>;

  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  /// Feeds more bytes; may be called any number of times before `finish`.
  void update(const void* data, std::size_t size);
  void update(std::string_view text) { update(text.data(), text.size()); }
  /// Pads, returns the digest and resets the object for reuse.
  Digest finish();

 private:
  void reset();

  evp_md_ctx_st* context_ = nullptr;
};

Sha256::Digest sha256(std::string_view data);
/// Lower-case hexadecimal SHA-256 of `data` (64 characters).
std::string sha256_hex(std::string_view data);
std::string to_hex(const std::uint8_t* data, std::size_t size);

/// Compares two equal-purpose byte strings in time that depends only on their
/// lengths, not on where they differ.
bool constant_time_equal(std::string_view a, std::string_view b);

}  // namespace loopid::server
