#include "server/auth.hpp"

#include <fstream>
#include <stdexcept>

#include "server/sha256.hpp"

namespace loopid::server {
namespace {

std::string trim(const std::string& s) {
  const auto begin = s.find_first_not_of(" \t\r\n");
  if (begin == std::string::npos) return {};
  const auto end = s.find_last_not_of(" \t\r\n");
  return s.substr(begin, end - begin + 1);
}

std::string raw_hash(const std::string& key) {
  const auto digest = sha256(key);
  return std::string(reinterpret_cast<const char*>(digest.data()), digest.size());
}

}  // namespace

ApiKeys ApiKeys::load(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read API key file " + path);
  ApiKeys keys;
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    line = trim(line);
    if (line.empty() || line[0] == '#') continue;
    std::string name, key;
    const auto colon = line.find(':');
    if (colon == std::string::npos) {
      key = line;
    } else {
      name = trim(line.substr(0, colon));
      key = trim(line.substr(colon + 1));
    }
    if (key.size() < 8) {
      throw std::runtime_error(path + ":" + std::to_string(number) + ": API key shorter than 8 characters");
    }
    const std::string hash = raw_hash(key);
    if (name.empty()) name = "key-" + to_hex(reinterpret_cast<const std::uint8_t*>(hash.data()), 4);
    for (const auto& e : keys.entries_) {
      if (e.name == name) throw std::runtime_error(path + ":" + std::to_string(number) + ": duplicate key name " + name);
      if (e.hash == hash) throw std::runtime_error(path + ":" + std::to_string(number) + ": duplicate key");
    }
    keys.entries_.push_back({name, hash});
  }
  if (keys.entries_.empty()) throw std::runtime_error("API key file " + path + " holds no keys");
  return keys;
}

std::optional<std::string> ApiKeys::authenticate(const std::string& authorization) const {
  static const std::string kScheme = "bearer ";
  if (authorization.size() <= kScheme.size()) return std::nullopt;
  for (std::size_t i = 0; i < kScheme.size(); ++i) {
    if (std::tolower(static_cast<unsigned char>(authorization[i])) != kScheme[i]) return std::nullopt;
  }
  const std::string presented = raw_hash(trim(authorization.substr(kScheme.size())));
  // Look at every entry so the time taken does not tell which (if any) matched.
  const Entry* match = nullptr;
  for (const auto& e : entries_) {
    if (constant_time_equal(e.hash, presented) && match == nullptr) match = &e;
  }
  if (match == nullptr) return std::nullopt;
  return match->name;
}

}  // namespace loopid::server
