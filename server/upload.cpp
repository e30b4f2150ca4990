#include "server/upload.hpp"

#include <httplib.h>

namespace loopid::server {

const std::string* Upload::part(const std::string& name) const {
  for (const auto& [n, content] : parts)
    if (n == name) return &content;
  return nullptr;
}

std::size_t Upload::count(const std::string& name) const {
  std::size_t k = 0;
  for (const auto& p : parts) k += p.first == name ? 1 : 0;
  return k;
}

std::size_t Upload::bytes() const {
  std::size_t total = body.size();
  for (const auto& p : parts) total += p.second.size();
  return total;
}

UploadStatus read_upload(const httplib::Request& req, const httplib::ContentReader& reader, std::size_t max_bytes,
                         Upload* out) {
  std::size_t total = 0;
  bool too_large = false;
  const auto take = [&](std::string* into, const char* data, std::size_t n) {
    if (n > max_bytes - total) {
      too_large = true;
      return false;  // stops reading (and inflating) here
    }
    total += n;
    into->append(data, n);
    return true;
  };
  bool ok = false;
  if (req.is_multipart_form_data()) {
    out->multipart = true;
    ok = reader(
        [&](const httplib::MultipartFormData& file) {
          out->parts.emplace_back(file.name, std::string());
          return true;
        },
        [&](const char* data, std::size_t n) {
          if (out->parts.empty()) return false;
          return take(&out->parts.back().second, data, n);
        });
  } else {
    if (const std::string length = req.get_header_value("Content-Length"); !length.empty()) {
      // Without an encoding the declared length is what arrives (it was
      // checked against the limit before): reserve once.
      if (!req.has_header("Content-Encoding")) {
        const auto n = std::strtoull(length.c_str(), nullptr, 10);
        if (n <= max_bytes) out->body.reserve(static_cast<std::size_t>(n));
      }
    }
    ok = reader([&](const char* data, std::size_t n) { return take(&out->body, data, n); });
  }
  if (too_large) return UploadStatus::kTooLarge;
  return ok ? UploadStatus::kOk : UploadStatus::kMalformed;
}

}  // namespace loopid::server
