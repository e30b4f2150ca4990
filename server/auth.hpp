#pragma once
/// \file auth.hpp
/// API keys from a file (one per line, "key" or "name:key"; blank lines and
/// lines starting with '#' are skipped). Only SHA-256 hashes of the keys are
/// kept in memory; a presented key is hashed and compared with every stored
/// hash in constant time.

#include <optional>
#include <string>
#include <vector>

namespace loopid::server {

class ApiKeys {
 public:
  /// No keys: authentication disabled.
  ApiKeys() = default;
  /// Throws std::runtime_error naming the file and line on problems.
  static ApiKeys load(const std::string& path);

  bool enabled() const { return !entries_.empty(); }
  std::size_t size() const { return entries_.size(); }
  /// The key's name (its owner id) for an `Authorization` header value
  /// "Bearer KEY", nullopt when missing or unknown.
  std::optional<std::string> authenticate(const std::string& authorization) const;

 private:
  struct Entry {
    std::string name;
    std::string hash;  // raw 32-byte SHA-256 of the key
  };
  std::vector<Entry> entries_;
};

}  // namespace loopid::server
