#pragma once
/// \file upload.hpp
/// Reading a request body with a cap on its decoded size. cpp-httplib
/// inflates `Content-Encoding: gzip|deflate|br` bodies as it reads them and
/// checks its payload limit against Content-Length only, so a 1 MB gzip body
/// may inflate to gigabytes; read through this, the body (or the sum of the
/// multipart parts) stops at `max_bytes` decoded bytes: 413.

#include <cstddef>
#include <string>
#include <utility>
#include <vector>

namespace httplib {
class ContentReader;
struct Request;
}  // namespace httplib

namespace loopid::server {

struct Upload {
  bool multipart = false;
  std::string body;                                         ///< not multipart
  std::vector<std::pair<std::string, std::string>> parts;   ///< multipart: (name, content), in order

  /// The content of the part `name`, or nullptr.
  const std::string* part(const std::string& name) const;
  std::size_t count(const std::string& name) const;
  std::size_t bytes() const;
};

enum class UploadStatus { kOk, kTooLarge, kMalformed };

/// Reads the body of `req` through `reader` into `out`, at most `max_bytes`
/// decoded. kMalformed: the body ended early, did not inflate, or is not
/// valid multipart.
UploadStatus read_upload(const httplib::Request& req, const httplib::ContentReader& reader, std::size_t max_bytes,
                         Upload* out);

}  // namespace loopid::server
