#include "server/http.hpp"

#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>
#include <vector>

#include "api/csv.hpp"
#include "api/errors.hpp"
#include "api/job.hpp"
#include "server/connections.hpp"
#include "server/log.hpp"
#include "server/problem.hpp"
#include "api/report.hpp"
#include "server/sha256.hpp"
#include "server/upload.hpp"
#include "server/util.hpp"

// Last: <httplib.h> pulls in <resolv.h>, whose `_res` macro breaks Eigen.
#include <httplib.h>

namespace loopid::server {
namespace {

using json = nlohmann::json;

// ---------------------------------------------------------------------------
// Per-request context. cpp-httplib runs the pre-routing handler, the route
// handler and the post-routing handler of one request on the same connection
// thread, so a thread-local carries the request id, route and owner through.

struct RequestContext {
  bool active = false;
  const void* request = nullptr;  ///< the httplib::Request this context belongs to
  std::string request_id;
  std::string route;
  std::string owner;
  std::string job_id;
  std::chrono::steady_clock::time_point start;
  nlohmann::json phases_ms;  ///< where the request's time went, for the log line
};

thread_local RequestContext t_context;

const char* kProblemJson = "application/problem+json";

std::string json_text(const json& j) { return j.dump(-1, ' ', false, json::error_handler_t::replace); }

void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(json_text(body), "application/json");
}

void send_problem(httplib::Response& res, const json& problem) {
  res.status = problem.value("status", 500);
  res.set_content(json_text(problem), kProblemJson);
}

void send_problem(httplib::Response& res, int status, const std::string& slug, const std::string& title,
                  const std::string& detail, const json& errors = json::array()) {
  send_problem(res, make_problem(status, slug, title, detail, errors));
}

/// A thrown problem: the handler wrapper turns it into the response.
struct ProblemException : std::exception {
  explicit ProblemException(json p) : problem(std::move(p)) {}
  const char* what() const noexcept override { return "problem"; }
  json problem;
};

[[noreturn]] void fail(int status, const std::string& slug, const std::string& title, const std::string& detail,
                       const json& errors = json::array()) {
  throw ProblemException(make_problem(status, slug, title, detail, errors));
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

/// The media type without parameters, lower case.
std::string media_type(const httplib::Request& req) {
  std::string type = req.get_header_value("Content-Type");
  if (auto semi = type.find(';'); semi != std::string::npos) type = type.substr(0, semi);
  type = lower(type);
  while (!type.empty() && type.back() == ' ') type.pop_back();
  while (!type.empty() && type.front() == ' ') type.erase(type.begin());
  return type;
}

bool is_json_type(const std::string& type) {
  return type == "application/json" || (type.size() > 5 && type.compare(type.size() - 5, 5, "+json") == 0);
}
bool is_csv_type(const std::string& type) { return type == "text/csv" || type == "application/csv"; }

/// A client-sent request id is echoed when it is short and plain; otherwise
/// a new one is made (it goes into logs and headers).
std::string request_id_from(const httplib::Request& req) {
  std::string id = req.get_header_value("X-Request-Id");
  bool ok = !id.empty() && id.size() <= 128;
  for (char c : id) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' || c == '.' || c == ':' || c == '/' ||
          c == '+' || c == '=')) {
      ok = false;
    }
  }
  return ok ? id : "req_" + random_hex(12);
}

/// Route template for metrics and logs (no std::regex: GCC 12 warns inside
/// its templates under the sanitizers).
std::string route_of(const std::string& path) {
  if (path == "/v1/jobs" || path == "/v1/datasets" || path == "/livez" || path == "/readyz" || path == "/metrics" ||
      path == "/v1/openapi.yaml") {
    return path;
  }
  auto segments_after = [&](const std::string& prefix) -> std::vector<std::string> {
    std::vector<std::string> parts;
    if (path.compare(0, prefix.size(), prefix) != 0) return parts;
    std::size_t pos = prefix.size();
    while (true) {
      const auto slash = path.find('/', pos);
      parts.push_back(path.substr(pos, slash == std::string::npos ? std::string::npos : slash - pos));
      if (slash == std::string::npos) break;
      pos = slash + 1;
    }
    return parts;
  };
  const auto job = segments_after("/v1/jobs/");
  if (job.size() == 1 && !job[0].empty()) return "/v1/jobs/{id}";
  if (job.size() == 2 && !job[0].empty() && job[1] == "result") return "/v1/jobs/{id}/result";
  if (job.size() == 2 && !job[0].empty() && job[1] == "report") return "/v1/jobs/{id}/report";
  if (job.size() == 2 && !job[0].empty() && job[1] == "model") return "/v1/jobs/{id}/model";
  const auto dataset = segments_after("/v1/datasets/");
  if (dataset.size() == 1 && !dataset[0].empty()) return "/v1/datasets/{id}";
  return "unmatched";
}

bool valid_id(const std::string& id, const std::string& prefix) {
  if (id.size() != prefix.size() + 32 || id.compare(0, prefix.size(), prefix) != 0) return false;
  return std::all_of(id.begin() + static_cast<long>(prefix.size()), id.end(),
                     [](char c) { return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'); });
}

/// Query parameters as a map; repeated names are rejected.
std::map<std::string, std::string> query_map(const httplib::Request& req) {
  std::map<std::string, std::string> out;
  for (const auto& [key, value] : req.params) {
    if (!out.emplace(key, value).second) {
      fail(400, "invalid-query", "Invalid query", "query parameter '" + key + "' is given more than once",
           json::array({{{"field", key}, {"message", "repeated parameter"}}}));
    }
  }
  return out;
}

void reject_unknown_params(const std::map<std::string, std::string>& params, std::initializer_list<const char*> known) {
  for (const auto& [key, value] : params) {
    bool found = false;
    for (const char* k : known) found = found || key == k;
    if (!found) {
      std::string list;
      for (const char* k : known) list += (list.empty() ? "" : ", ") + std::string(k);
      fail(400, "invalid-query", "Unknown query parameter",
           "unknown query parameter '" + key + "'" + (list.empty() ? " (this endpoint takes none)" : " (known: " + list + ")"),
           json::array({{{"field", key}, {"message", "unknown parameter"}}}));
    }
  }
}

json job_links(const std::string& id) {
  const std::string self = "/v1/jobs/" + id;
  return {{"self", self}, {"result", self + "/result"}, {"report", self + "/report"}, {"model", self + "/model"}};
}

json optional_time(const std::optional<std::int64_t>& ms) {
  if (!ms) return nullptr;
  return rfc3339(*ms);
}

/// Job status JSON of docs/api.md ("Job status"), without the result.
json job_status(const JobRecord& job) {
  json status = {{"id", job.id},
                 {"status", to_string(job.state)},
                 {"created_at", rfc3339(job.created_at)},
                 {"started_at", optional_time(job.started_at)},
                 {"finished_at", optional_time(job.finished_at)},
                 {"progress", job.state == JobState::kSucceeded ? 1.0 : job.progress},
                 {"stage", job.state == JobState::kQueued    ? "queued"
                           : job.state == JobState::kRunning ? api::stage_at(job.progress)
                                                             : "done"},
                 {"attempt", job.attempt},
                 {"error", nullptr},
                 {"result", nullptr},
                 {"links", job_links(job.id)}};
  if (!job.error.empty()) {
    try {
      status["error"] = json::parse(job.error);
    } catch (const json::exception&) {
      status["error"] = make_problem(500, "internal", "Internal error", "stored error unreadable");
    }
  }
  if (job.cancel_requested && !is_terminal(job.state)) status["cancel_requested"] = true;
  if (job.timeout_s > 0) status["timeout_s"] = job.timeout_s;
  return status;
}

/// A connection task queue with a fixed number of threads and a bounded
/// backlog: when every thread is busy and the backlog is full, the accept
/// loop waits (the kernel's listen queue then holds new connections) instead
/// of queueing without limit as cpp-httplib's ThreadPool does.
class BoundedTaskQueue final : public httplib::TaskQueue {
 public:
  BoundedTaskQueue(std::size_t threads, std::size_t backlog) : backlog_(backlog) {
    for (std::size_t i = 0; i < threads; ++i) threads_.emplace_back([this] { work(); });
  }
  ~BoundedTaskQueue() override = default;

  void enqueue(std::function<void()> fn) override {
    std::unique_lock<std::mutex> lock(mutex_);
    space_.wait(lock, [&] { return tasks_.size() < backlog_ || shutdown_; });
    tasks_.push_back(std::move(fn));
    lock.unlock();
    ready_.notify_one();
  }

  void shutdown() override {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      shutdown_ = true;
    }
    ready_.notify_all();
    space_.notify_all();
    for (auto& t : threads_) t.join();
  }

 private:
  void work() {
    for (;;) {
      std::function<void()> fn;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        ready_.wait(lock, [&] { return !tasks_.empty() || shutdown_; });
        if (tasks_.empty()) return;
        fn = std::move(tasks_.front());
        tasks_.pop_front();
      }
      space_.notify_one();
      fn();
    }
  }

  std::size_t backlog_;
  std::vector<std::thread> threads_;
  std::deque<std::function<void()>> tasks_;
  std::mutex mutex_;
  std::condition_variable ready_, space_;
  bool shutdown_ = false;
};

}  // namespace

struct HttpApi::Impl {
  const ServerConfig& config;
  JobService& jobs;
  JobStore& store;
  Metrics& metrics;
  const ApiKeys& keys;
  GuardedServer server;
  socket_t listen_socket = INVALID_SOCKET;  ///< the last socket cpp-httplib created for listening
  std::atomic<int> active_waits{0};         ///< GET ?wait= requests blocked right now

  int max_waits() const { return std::max(1, config.http_threads * 3 / 4); }

  Impl(const ServerConfig& c, JobService& j, JobStore& s, Metrics& m, const ApiKeys& k)
      : config(c),
        jobs(j),
        store(s),
        metrics(m),
        keys(k),
        server(connection_limits(c), [this](int status, const std::string& remote) {
          metrics.observe_request("connection", "-", status, 0.0);
          log::warn(status == 408 ? "slow client closed" : "client over its connection cap",
                    {{"status", status}, {"remote", remote}});
        }) {
    setup();
  }

  static ConnectionLimits connection_limits(const ServerConfig& c) {
    ConnectionLimits limits;
    limits.header_timeout_s = c.header_timeout_s;
    limits.keep_alive_timeout_s = c.keep_alive_timeout_s;
    limits.max_per_client = static_cast<std::size_t>(std::max(0, c.max_client_connections));
    limits.retry_after_s = c.retry_after_s;
    return limits;
  }

  bool metrics_need_key() const {
    return config.metrics_auth == "on" || (config.metrics_auth == "auto" && keys.enabled());
  }

  bool sees_everything() const { return !keys.enabled(); }

  bool visible(const std::string& owner) const { return sees_everything() || owner == t_context.owner; }

  JobRecord load_job(const std::string& id) {
    if (valid_id(id, "job_")) {
      if (auto job = store.get_job(id); job && visible(job->owner)) {
        t_context.job_id = id;
        return *job;
      }
    }
    fail(404, "not-found", "Job not found", "no job with id '" + id + "'");
  }

  /// The job status as JSON text, with the stored result of a succeeded
  /// job spliced in as it is (not parsed and printed again: it is large and
  /// the store holds exactly the text the worker printed).
  std::string status_text(JobRecord job) {
    if (job.state == JobState::kRunning) {
      if (auto live = jobs.live_progress(job.id)) job.progress = std::max(job.progress, *live);
    }
    json status = job_status(job);
    std::optional<std::string> result;
    if (job.state == JobState::kSucceeded) result = store.get_result(job.id);
    if (!result) return json_text(status);
    status.erase("result");
    std::string text = json_text(status);
    text.pop_back();  // the closing brace
    text.reserve(text.size() + result->size() + 12);
    text += ",\"result\":";
    text += *result;
    text += '}';
    return text;
  }

  void send_status(httplib::Response& res, int code, const JobRecord& job) {
    res.status = code;
    res.set_content(status_text(job), "application/json");
  }

  void retry_after(httplib::Response& res) { res.set_header("Retry-After", std::to_string(config.retry_after_s)); }

  // ---- wrappers ----------------------------------------------------------

  using RouteHandler = std::function<void(const httplib::Request&, httplib::Response&)>;

  /// Turns thrown problems and input errors into problem responses; other
  /// exceptions reach the exception handler.
  httplib::Server::Handler wrap(RouteHandler handler) {
    return [this, handler](const httplib::Request& req, httplib::Response& res) {
      GuardedServer::body_received();
      // From the headers to the handler: reading the body.
      if (!req.body.empty()) {
        t_context.phases_ms["read"] =
            std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_context.start).count();
      }
      run_guarded(res, [&] { handler(req, res); });
    };
  }

  using UploadHandler = std::function<void(const httplib::Request&, const Upload&, httplib::Response&)>;

  /// A POST route: the body is read here (through cpp-httplib's content
  /// reader, so that an encoded body is capped at --max-upload-mb decoded),
  /// then handed to `handler`.
  httplib::Server::HandlerWithContentReader wrap_upload(UploadHandler handler) {
    return [this, handler](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader& reader) {
      Upload upload;
      const UploadStatus read = read_upload(req, reader, static_cast<std::size_t>(config.max_upload_bytes()), &upload);
      GuardedServer::body_received();
      t_context.phases_ms["read"] =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_context.start).count();
      if (read != UploadStatus::kOk) {
        // The rest of the body is unread: the connection cannot be reused.
        res.set_header("Connection", "close");
        if (read == UploadStatus::kTooLarge) {
          send_problem(res, 413, "too-large", "Upload too large",
                       "the body decodes to more than the limit of " + std::to_string(config.max_upload_mb) +
                           " MiB (--max-upload-mb)");
        } else {
          send_problem(res, 400, "invalid-request", "Malformed body",
                       req.is_multipart_form_data()
                           ? "the multipart body is malformed or ends early"
                           : "the body ended before its Content-Length, or its Content-Encoding does not decode");
        }
        return;
      }
      run_guarded(res, [&] { handler(req, upload, res); });
    };
  }

  /// Turns thrown problems, input errors and store outages into problem
  /// responses; other exceptions reach the exception handler (500).
  template <class F>
  void run_guarded(httplib::Response& res, F&& body) {
    try {
      body();
    } catch (const ProblemException& p) {
      send_problem(res, p.problem);
    } catch (const api::InputError& e) {
      send_problem(res, problem_from_input_error(e));
    } catch (const StoreUnavailable& e) {
      log::error("store unavailable", {{"request_id", t_context.request_id}, {"route", t_context.route},
                                       {"error", e.what()}});
      res.headers.erase("Location");
      retry_after(res);
      send_problem(res, 503, "store-unavailable", "Store unavailable",
                   "the job store cannot write right now (for example a full disk); nothing of this request was "
                   "kept; retry later");
    }
  }

  // ---- hooks -------------------------------------------------------------

  httplib::Server::HandlerResponse pre_routing(const httplib::Request& req, httplib::Response& res) {
    if (!(t_context.active && t_context.request == &req)) {
      // (Already set up when an Expect: 100-continue check ran first.)
      t_context = RequestContext{};
      t_context.active = true;
      t_context.request = &req;
      t_context.start = std::chrono::steady_clock::now();
      t_context.request_id = request_id_from(req);
      t_context.route = route_of(req.path);
    }
    if (!res.has_header("X-Request-Id")) res.set_header("X-Request-Id", t_context.request_id);
    if (!GuardedServer::headers_received()) {
      // The header deadline closed the connection meanwhile.
      res.set_header("Connection", "close");
      send_problem(res, 408, "request-timeout", "Request timeout", "the request was not received in time");
      return httplib::Server::HandlerResponse::Handled;
    }

    // Framing (RFC 9112 section 6): a body is read only with Content-Length,
    // and only for POST (and DELETE); everything else that announces a body
    // is rejected before it is read. The connection is closed after such an
    // answer: its unread body cannot be told apart from a next request.
    const bool has_length = req.has_header("Content-Length");
    const bool has_transfer_encoding = req.has_header("Transfer-Encoding");
    if (has_length && has_transfer_encoding) {
      res.set_header("Connection", "close");
      send_problem(res, 400, "invalid-request", "Conflicting framing",
                   "the request has both Content-Length and Transfer-Encoding; send one (Content-Length)");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (req.get_header_value_count("Content-Length") > 1) {
      res.set_header("Connection", "close");
      send_problem(res, 400, "invalid-request", "Bad Content-Length", "Content-Length is given more than once");
      return httplib::Server::HandlerResponse::Handled;
    }
    // cpp-httplib reads a body for POST, PUT and PATCH always (until the
    // peer closes when there is no length) and for DELETE with a length; on
    // any other method the bytes would stay unread.
    const bool always_body = req.method == "POST" || req.method == "PUT" || req.method == "PATCH";
    const bool takes_body = always_body || req.method == "DELETE";
    if (!takes_body && (has_transfer_encoding || (has_length && req.get_header_value("Content-Length") != "0"))) {
      res.set_header("Connection", "close");
      send_problem(res, 400, "invalid-request", "Unexpected body", req.method + " requests take no body");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (always_body && !has_length && !has_transfer_encoding) {
      res.set_header("Connection", "close");
      send_problem(res, 411, "length-required", "Length required",
                   "a " + req.method + " must carry Content-Length (an empty body: Content-Length: 0); with curl use "
                   "--data-binary @FILE");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (req.method == "POST" && req.has_header("Content-Encoding")) {
      const std::string encoding = req.get_header_value("Content-Encoding");
      if (encoding != "gzip" && encoding != "deflate" && encoding != "br" && encoding != "identity") {
        res.set_header("Connection", "close");
        send_problem(res, 415, "unsupported-media-type", "Unsupported Content-Encoding",
                     "Content-Encoding '" + api::excerpt(encoding) + "' is not accepted (use gzip, deflate, br or none)");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    if (has_length) {
      const auto length = parse_int(req.get_header_value("Content-Length"));
      const std::string text = req.get_header_value("Content-Length");
      const bool digits = !text.empty() && std::all_of(text.begin(), text.end(), [](char c) { return c >= '0' && c <= '9'; });
      if (!length || !digits || *length < 0) {
        res.set_header("Connection", "close");
        send_problem(res, 400, "invalid-request", "Bad Content-Length",
                     "Content-Length is not a non-negative decimal number");
        return httplib::Server::HandlerResponse::Handled;
      }
      if (*length > config.max_upload_bytes()) {
        res.set_header("Connection", "close");
        send_problem(res, 413, "too-large", "Upload too large",
                     "the body has " + std::to_string(*length) + " bytes; the limit is " +
                         std::to_string(config.max_upload_mb) + " MiB (--max-upload-mb)");
        return httplib::Server::HandlerResponse::Handled;
      }
    } else if (has_transfer_encoding) {
      res.set_header("Connection", "close");
      send_problem(res, 411, "length-required", "Length required",
                   "uploads must carry Content-Length (chunked transfer encoding is not accepted); with curl use "
                   "--data-binary @FILE");
      return httplib::Server::HandlerResponse::Handled;
    }

    // Authentication on every /v1 route (and /metrics when it needs a key),
    // before any body is read.
    const bool needs_key = req.path.rfind("/v1/", 0) == 0 || (req.path == "/metrics" && metrics_need_key());
    if (keys.enabled() && needs_key) {
      const auto owner = keys.authenticate(req.get_header_value("Authorization"));
      if (!owner) {
        res.set_header("WWW-Authenticate", "Bearer realm=\"loopid\"");
        if (has_length && req.get_header_value("Content-Length") != "0") res.set_header("Connection", "close");
        send_problem(res, 401, "unauthorized", "Unauthorized",
                     req.has_header("Authorization") ? "the API key is not valid"
                                                     : "this server needs an API key: send Authorization: Bearer KEY");
        return httplib::Server::HandlerResponse::Handled;
      }
      t_context.owner = *owner;
    } else if (needs_key && req.path == "/metrics") {
      // --metrics-auth on without --api-keys: nobody can read the metrics.
      res.set_header("WWW-Authenticate", "Bearer realm=\"loopid\"");
      send_problem(res, 401, "unauthorized", "Unauthorized", "the metrics need an API key and this server has none");
      return httplib::Server::HandlerResponse::Handled;
    }

    // cpp-httplib parses form-encoded bodies itself and caps them at 8 KiB;
    // a CSV sent without a Content-Type (curl's default) would fail obscurely.
    if (req.method == "POST" && media_type(req) == "application/x-www-form-urlencoded") {
      res.set_header("Connection", "close");
      send_problem(res, 415, "unsupported-media-type", "Unsupported media type",
                   "send CSV as Content-Type: text/csv (curl -H 'Content-Type: text/csv' --data-binary @run.csv), "
                   "a JSON spec as application/json, or multipart/form-data");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (has_length && takes_body) {
      GuardedServer::reading_body(static_cast<std::size_t>(parse_int(req.get_header_value("Content-Length")).value_or(0)));
    }
    return httplib::Server::HandlerResponse::Unhandled;
  }

  /// "Expect: 100-continue": the same size and auth checks as pre-routing,
  /// so a client that waits for the go-ahead never sends a rejected body.
  int expect_continue(const httplib::Request& req, httplib::Response& res) {
    if (pre_routing(req, res) == httplib::Server::HandlerResponse::Handled) return res.status;
    return 100;
  }

  httplib::Server::HandlerResponse on_error(const httplib::Request& req, httplib::Response& res) {
    if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;
    const int status = res.status;
    std::string detail;
    if (status == 404) {
      detail = "no route " + req.method + " " + req.path;
    } else if (status == 413) {
      detail = "the body is larger than the limit of " + std::to_string(config.max_upload_mb) + " MiB";
    } else if (status == 414) {
      detail = "the request target is too long";
    } else if (status == 400) {
      detail = "the request could not be parsed as HTTP";
    } else {
      detail = status_title(status);
    }
    send_problem(res, status, status == 404 ? "not-found" : "http-" + std::to_string(status), status_title(status),
                 detail);
    return httplib::Server::HandlerResponse::Handled;
  }

  void on_exception(const httplib::Request& req, httplib::Response& res, std::exception_ptr ep) {
    std::string what = "unknown exception";
    try {
      if (ep) std::rethrow_exception(ep);
    } catch (const std::exception& e) {
      what = e.what();
    } catch (...) {
    }
    log::error("request failed with an internal error",
               {{"request_id", t_context.request_id}, {"route", t_context.route}, {"method", req.method},
                {"error", what}, {"job_id", t_context.job_id}});
    res.headers.erase("Location");
    send_problem(res, 500, "internal", "Internal server error",
                 "the server could not complete the request; quote request id " + t_context.request_id);
  }

  void post_routing(const httplib::Request& req, httplib::Response& res) {
    if (!t_context.active) {
      // cpp-httplib answered before routing (malformed request line or
      // headers, URI too long): no context was set up.
      t_context = RequestContext{};
      t_context.request_id = "req_" + random_hex(12);
      t_context.route = "unparsed";
      t_context.start = std::chrono::steady_clock::now();
    }
    if (!res.has_header("X-Request-Id")) res.set_header("X-Request-Id", t_context.request_id);
    // A client told to come back later reconnects then: were the connection
    // kept, it would meet the keep-alive timeout's close.
    if (res.has_header("Retry-After")) res.set_header("Connection", "close");
    GuardedServer::responding(res.body.size(), res.get_header_value("Connection") == "close");
    res.set_header("X-Content-Type-Options", "nosniff");
    res.set_header("Cache-Control", "no-store");
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_context.start).count();
    metrics.observe_request(t_context.route, req.method.empty() ? "-" : req.method, res.status, seconds);
    json fields = {{"request_id", t_context.request_id}, {"route", t_context.route},    {"method", req.method},
                   {"path", req.path},                   {"status", res.status},        {"duration_ms", seconds * 1000.0},
                   {"job_id", t_context.job_id},         {"owner", t_context.owner},    {"remote", req.remote_addr}};
    if (!t_context.phases_ms.is_null()) fields["phases_ms"] = std::move(t_context.phases_ms);
    if (t_context.route == "unparsed") {
      log::debug("request", fields);
    } else if (res.status == 503 || res.status == 429) {
      log::warn("request", fields);
    } else if (res.status >= 500) {
      log::error("request", fields);
    } else {
      log::info("request", fields);
    }
    t_context.active = false;
    t_context.request = nullptr;
  }

  // ---- routes ------------------------------------------------------------

  /// Builds the JSON job spec from any of the three submission forms.
  json spec_from_request(const httplib::Request& req, const Upload& upload,
                         const std::map<std::string, std::string>& params) {
    const std::string type = media_type(req);
    if (is_json_type(type)) {
      if (!params.empty()) {
        fail(400, "invalid-query", "Unexpected query parameters",
             "a JSON job spec carries its fields in the body; query parameters are for text/csv uploads",
             json::array({{{"field", params.begin()->first}, {"message", "not allowed with a JSON body"}}}));
      }
      json spec = api::parse_json_text(upload.body, "request body");
      if (!spec.is_object()) {
        fail(400, "invalid-input", "Invalid job spec", "the job spec must be a JSON object",
             json::array({{{"field", ""}, {"message", "expected an object"}}}));
      }
      return spec;
    }
    if (is_csv_type(type)) return api::spec_from_query(upload.body, params);
    if (type == "multipart/form-data") return spec_from_multipart(upload, params);
    if (type.empty()) {
      fail(415, "unsupported-media-type", "Missing Content-Type",
           "say what the body is: Content-Type application/json (job spec), text/csv (data, spec fields as query "
           "parameters) or multipart/form-data (parts data, spec, validation, prior)");
    }
    fail(415, "unsupported-media-type", "Unsupported media type",
         "Content-Type '" + type + "' is not accepted; use application/json, text/csv or multipart/form-data");
  }

  json spec_from_multipart(const Upload& upload, const std::map<std::string, std::string>& params) {
    static const char* const kParts[] = {"data", "spec", "validation", "prior"};
    for (const auto& [name, part] : upload.parts) {
      bool known = false;
      for (const char* p : kParts) known = known || name == p;
      if (!known) {
        fail(400, "invalid-input", "Unknown multipart part",
             "unknown part '" + api::excerpt(name) + "' (known: data, spec, validation, prior)",
             json::array({{{"field", api::excerpt(name)}, {"message", "unknown part"}}}));
      }
      if (upload.count(name) > 1) {
        fail(400, "invalid-input", "Repeated multipart part", "part '" + name + "' is given more than once",
             json::array({{{"field", name}, {"message", "repeated part"}}}));
      }
    }
    json spec = json::object();
    if (const std::string* data = upload.part("data")) {
      spec = api::spec_from_query(*data, params);
    } else if (!params.empty()) {
      fail(400, "invalid-query", "Unexpected query parameters",
           "query parameters set spec fields for a 'data' part; there is none",
           json::array({{{"field", params.begin()->first}, {"message", "no data part"}}}));
    }
    if (const std::string* spec_part = upload.part("spec")) {
      const json part = api::parse_json_text(*spec_part, "spec part");
      if (!part.is_object()) {
        fail(400, "invalid-input", "Invalid job spec", "the 'spec' part must be a JSON object",
             json::array({{{"field", "spec"}, {"message", "expected an object"}}}));
      }
      for (auto it = part.begin(); it != part.end(); ++it) {
        if (spec.contains(it.key())) {
          fail(400, "invalid-input", "Conflicting job spec",
               "'" + it.key() + "' is given both in the 'spec' part and by the 'data' part or a query parameter",
               json::array({{{"field", it.key()}, {"message", "given twice"}}}));
        }
        spec[it.key()] = it.value();
      }
    }
    if (const std::string* validation = upload.part("validation")) {
      if (spec.contains("validation")) {
        fail(400, "invalid-input", "Conflicting job spec", "'validation' is given both as a part and in the spec",
             json::array({{{"field", "validation"}, {"message", "given twice"}}}));
      }
      spec["validation"] = {{"dataset", {{"csv", *validation}}}};
    }
    if (const std::string* prior = upload.part("prior")) {
      if (spec.contains("prior_model")) {
        fail(400, "invalid-input", "Conflicting job spec", "'prior_model' is given both as a part and in the spec",
             json::array({{{"field", "prior_model"}, {"message", "given twice"}}}));
      }
      spec["prior_model"] = api::parse_json_text(*prior, "prior part");
    }
    if (!spec.contains("dataset")) {
      fail(400, "invalid-input", "Missing dataset",
           "a multipart submission needs a 'data' part (CSV) or a 'spec' part with a dataset",
           json::array({{{"field", "data"}, {"message", "missing"}}}));
    }
    return spec;
  }

  void post_job(const httplib::Request& req, const Upload& upload, httplib::Response& res) {
    if (jobs.draining()) {
      retry_after(res);
      fail(503, "draining", "Shutting down", "the server is shutting down and takes no new jobs; retry shortly");
    }
    LapTimer timer;
    json& phases = t_context.phases_ms;
    const auto params = query_map(req);
    json spec = spec_from_request(req, upload, params);
    phases["spec"] = timer.lap();
    // The long strings (CSV bodies) are stored and hashed as raw bytes, the
    // rest as canonical JSON text.
    std::vector<SpecPayload> payloads = extract_payloads(spec);
    const std::string canonical = json_text(spec);
    phases["canonical"] = timer.lap();
    // The request hash serves idempotent replays only.
    const std::string body_hash = req.has_header("Idempotency-Key") ? spec_digest(canonical, payloads) : std::string();
    phases["hash"] = timer.lap();
    const std::string key = req.get_header_value("Idempotency-Key");
    if (req.has_header("Idempotency-Key")) {
      const bool printable = std::all_of(key.begin(), key.end(), [](char c) { return c > 0x20 && c < 0x7f; });
      if (key.empty() || key.size() > 255 || !printable) {
        fail(400, "invalid-request", "Invalid Idempotency-Key",
             "Idempotency-Key must be 1 to 255 printable characters without spaces");
      }
      if (replay_idempotent(key, body_hash, res)) return;
    }
    restore_payloads(spec, payloads);
    auto parsed = std::make_shared<api::JobSpec>(
        api::parse_job_spec(spec, make_dataset_resolver(store, t_context.owner, sees_everything())));
    check_limits(*parsed);
    payloads = extract_payloads(spec);
    phases["parse"] = timer.lap();

    NewJob job;
    job.id = "job_" + random_hex(16);
    job.owner = t_context.owner;
    job.spec = canonical;
    job.payloads = std::move(payloads);
    job.request_id = t_context.request_id;
    job.idempotency_key = key;
    job.body_sha256 = body_hash;
    job.timeout_s = parsed->timeout_s;
    job.created_at = now_ms();
    t_context.job_id = job.id;
    const AdmitResult admitted = jobs.submit(job, std::move(parsed));
    phases["store"] = timer.lap();
    switch (admitted) {
      case AdmitResult::kCreated: break;
      case AdmitResult::kQueueFull:
        retry_after(res);
        fail(503, "busy", "Queue full",
             "the job queue is full (" + std::to_string(jobs.options().queue_size) + " queued jobs); retry later");
      case AdmitResult::kOwnerLimit:
        retry_after(res);
        fail(429, "too-many-jobs", "Too many jobs",
             "this API key already has " + std::to_string(jobs.options().max_jobs_per_owner) +
                 " queued or running jobs; retry when some have finished");
      case AdmitResult::kDuplicateKey:
        t_context.job_id.clear();
        if (replay_idempotent(key, body_hash, res)) return;
        fail(409, "conflict", "Conflict", "a concurrent request used the same Idempotency-Key; retry");
    }
    log::info("job queued", {{"request_id", t_context.request_id}, {"job_id", job.id}, {"owner", job.owner}});
    std::optional<JobRecord> stored;
    try {
      stored = store.get_job(job.id);
    } catch (const StoreUnavailable&) {
      // The job is stored: it must not be answered as "nothing kept".
    }
    res.set_header("Location", "/v1/jobs/" + job.id);
    if (stored) {
      send_status(res, 202, *stored);
    } else {
      // Admitted, but not readable back just now: the status as admitted.
      JobRecord admitted_job;
      admitted_job.id = job.id;
      admitted_job.owner = job.owner;
      admitted_job.created_at = job.created_at;
      admitted_job.timeout_s = job.timeout_s;
      send_status(res, 202, admitted_job);
    }
    phases["respond"] = timer.lap();
  }

  /// Server resource limits on a parsed job (memory and time grow with the
  /// data size and the ARX regression width); 422 naming the field.
  void check_limits(const Dataset& data, const std::string& field) {
    const long channels = data.num_inputs() + data.num_outputs() + static_cast<long>(data.r.rows()) +
                          static_cast<long>(data.uf.rows());
    if (channels > config.max_channels) {
      fail(422, "limit-exceeded", "Too many signals",
           field + " has " + std::to_string(channels) + " signals; this server takes at most " +
               std::to_string(config.max_channels) + " (--max-channels)",
           json::array({{{"field", field}, {"message", "too many signals"}}}));
    }
    if (data.samples() > config.max_samples) {
      fail(422, "limit-exceeded", "Too many samples",
           field + " has " + std::to_string(data.samples()) + " samples; this server takes at most " +
               std::to_string(config.max_samples) + " (--max-samples)",
           json::array({{{"field", field}, {"message", "too many samples"}}}));
    }
  }

  void check_limits(const api::JobSpec& spec) {
    if (spec.timeout_s > config.max_job_timeout_s) {
      fail(422, "limit-exceeded", "Timeout too long",
           "timeout_s " + std::to_string(spec.timeout_s) + " is above this server's limit of " +
               std::to_string(config.max_job_timeout_s) + " s (--max-job-timeout)",
           json::array({{{"field", "timeout_s"}, {"message", "above the server limit"}}}));
    }
    check_limits(spec.data, "dataset");
    if (spec.validation) check_limits(*spec.validation, "validation.dataset");
    const auto too_many = [&](long n, long limit, const std::string& field, const std::string& what,
                              const char* flag) {
      if (n <= limit) return;
      fail(422, "limit-exceeded", "Model too large",
           field + " has " + std::to_string(n) + " " + what + "; this server takes at most " + std::to_string(limit) +
               " (" + flag + ")",
           json::array({{{"field", field}, {"message", "too large for this server"}}}));
    };
    if (spec.prior) too_many(spec.prior->A.rows(), config.max_model_states, "prior_model", "states", "--max-model-states");
    if (spec.prior_controller) {
      too_many(spec.prior_controller->order(), config.max_model_states, "prior_model.controller", "states",
               "--max-model-states");
    }
    too_many(spec.options.era.order, config.max_order, "order", "states", "--max-order");
    const auto& arx = spec.options.arx;
    const long p = arx.markov_order > 0 ? arx.markov_order : arx.max_markov_order;
    const long width = p * (spec.data.num_inputs() + spec.data.num_outputs());
    if (width > config.max_regressors) {
      fail(422, "limit-exceeded", "Regression too large",
           "markov_order " + std::to_string(p) + " x " +
               std::to_string(spec.data.num_inputs() + spec.data.num_outputs()) + " inputs and outputs = " +
               std::to_string(width) + " regressors; this server takes at most " +
               std::to_string(config.max_regressors) + " (--max-regressors)",
           json::array({{{"field", "markov_order"}, {"message", "too large for this server"}}}));
    }
  }

  /// Answers a repeated Idempotency-Key: true when the response was written.
  bool replay_idempotent(const std::string& key, const std::string& body_hash, httplib::Response& res) {
    auto existing = store.find_by_idempotency_key(t_context.owner, key);
    if (!existing) return false;
    t_context.job_id = existing->id;
    if (existing->body_sha256 != body_hash) {
      fail(422, "idempotency-key-reused", "Idempotency-Key reused",
           "Idempotency-Key '" + key + "' was used for job " + existing->id + " with a different request body",
           json::array({{{"field", "Idempotency-Key"}, {"message", "already used with another body"}}}));
    }
    res.set_header("Location", "/v1/jobs/" + existing->id);
    res.set_header("Idempotent-Replayed", "true");
    send_status(res, 200, *existing);
    return true;
  }

  void get_job(const httplib::Request& req, httplib::Response& res) {
    const auto params = query_map(req);
    reject_unknown_params(params, {"wait"});
    LapTimer timer;
    JobRecord job = load_job(req.matches[1]);
    if (auto it = params.find("wait"); it != params.end()) {
      const auto seconds = parse_double(it->second);
      if (!seconds || *seconds < 0) {
        fail(400, "invalid-query", "Invalid wait", "wait must be a number of seconds between 0 and 60",
             json::array({{{"field", "wait"}, {"message", "expected seconds in [0, 60]"}}}));
      }
      const double capped = std::min(*seconds, 60.0);
      if (!is_terminal(job.state) && capped > 0) {
        // Long polls hold a connection thread each; past the cap the answer
        // comes at once with Retry-After, so the other routes keep threads.
        if (active_waits.fetch_add(1) < max_waits()) {
          try {
            if (auto waited = jobs.wait(job.id, std::chrono::milliseconds(static_cast<long>(capped * 1000.0)))) {
              job = *waited;
            }
          } catch (...) {
            --active_waits;
            throw;
          }
        } else {
          res.set_header("Retry-After", "1");
        }
        --active_waits;
      }
      t_context.phases_ms["wait"] = timer.lap();
    }
    send_status(res, 200, job);
    t_context.phases_ms["respond"] = timer.lap();
  }

  void get_result(const httplib::Request& req, httplib::Response& res) {
    reject_unknown_params(query_map(req), {});
    const JobRecord job = load_job(req.matches[1]);
    if (job.state == JobState::kSucceeded) {
      if (auto result = store.get_result(job.id)) {
        res.status = 200;
        res.set_content(*result, "application/json");
        return;
      }
    }
    json problem = make_problem(409, "no-result", "No result",
                                job.state == JobState::kFailed || job.state == JobState::kCancelled
                                    ? "job " + job.id + " ended " + to_string(job.state) + " without a result"
                                    : "job " + job.id + " is " + to_string(job.state) + "; the result is not ready");
    problem["job_status"] = to_string(job.state);
    if (!job.error.empty()) problem["job_error"] = json::parse(job.error, nullptr, false);
    if (!is_terminal(job.state)) retry_after(res);
    send_problem(res, problem);
  }

  void delete_job(const httplib::Request& req, httplib::Response& res) {
    reject_unknown_params(query_map(req), {});
    const JobRecord job = load_job(req.matches[1]);
    const auto state = jobs.cancel(job.id, t_context.request_id);
    if (!state) fail(404, "not-found", "Job not found", "no job with id '" + job.id + "'");
    if (*state == JobState::kSucceeded || *state == JobState::kFailed) {
      fail(409, "already-finished", "Job already finished",
           "job " + job.id + " already ended " + to_string(*state) + "; there is nothing to cancel");
    }
    log::info("job cancel requested", {{"request_id", t_context.request_id}, {"job_id", job.id}, {"was", to_string(job.state)}});
    auto now = store.get_job(job.id);
    send_status(res, 202, now ? *now : job);
  }

  void list_jobs(const httplib::Request& req, httplib::Response& res) {
    const auto params = query_map(req);
    reject_unknown_params(params, {"status", "page_size", "page_token"});
    ListQuery query;
    query.owner = t_context.owner;
    query.all_owners = sees_everything();
    if (auto it = params.find("status"); it != params.end()) {
      query.state = job_state_from_string(it->second);
      if (!query.state) {
        fail(400, "invalid-query", "Invalid status filter",
             "status must be one of queued, running, succeeded, failed, cancelled; got '" + it->second + "'",
             json::array({{{"field", "status"}, {"message", "unknown status"}}}));
      }
    }
    if (auto it = params.find("page_size"); it != params.end()) {
      const auto size = parse_int(it->second);
      if (!size || *size < 1 || *size > 200) {
        fail(400, "invalid-query", "Invalid page_size", "page_size must be an integer from 1 to 200",
             json::array({{{"field", "page_size"}, {"message", "expected 1..200"}}}));
      }
      query.page_size = static_cast<int>(*size);
    }
    if (auto it = params.find("page_token"); it != params.end()) {
      const auto decoded = base64url_decode(it->second);
      std::optional<long long> seq;
      if (decoded && decoded->rfind("v1:", 0) == 0) seq = parse_int(decoded->substr(3));
      if (!seq) {
        fail(400, "invalid-query", "Invalid page_token", "page_token is not one this server issued",
             json::array({{{"field", "page_token"}, {"message", "unknown token"}}}));
      }
      query.before_seq = *seq;
    }
    const ListPage page = store.list_jobs(query);
    json list = json::array();
    for (const auto& job : page.jobs) list.push_back(job_status(job));
    json body = {{"jobs", list}, {"next_page_token", nullptr}};
    if (page.next_before_seq) body["next_page_token"] = base64url_encode("v1:" + std::to_string(*page.next_before_seq));
    send_json(res, 200, body);
  }

  void post_dataset(const httplib::Request& req, const Upload& upload, httplib::Response& res) {
    reject_unknown_params(query_map(req), {});
    const std::string type = media_type(req);
    std::string content_type;
    if (is_csv_type(type)) {
      content_type = "text/csv";
    } else if (is_json_type(type)) {
      content_type = "application/json";
    } else {
      fail(415, "unsupported-media-type", "Unsupported media type",
           "a dataset is text/csv or application/json ({\"dt\": .., \"signals\": {..}})");
    }
    if (upload.multipart) fail(415, "unsupported-media-type", "Unsupported media type", "a dataset is not multipart");
    api::DatasetOptions options;
    options.source = "request body";
    const Dataset data = api::parse_dataset_text(upload.body, content_type, options);
    check_limits(data, "dataset");
    const std::string digest = sha256_hex(upload.body);
    DatasetRecord record;
    record.owner = t_context.owner;
    record.sha256 = digest;
    record.id = "ds_" + sha256_hex(record.owner + '\n' + digest).substr(0, 32);
    record.content_type = content_type;
    record.body = upload.body;
    record.created_at = now_ms();
    json columns = {{"inputs", data.input_names},
                    {"outputs", data.output_names},
                    {"references", data.reference_names},
                    {"feedback", data.feedback_names}};
    json meta = {{"samples", data.samples()}, {"dt", data.dt}, {"t0", data.t0}, {"columns", columns},
                 {"content_type", content_type}, {"bytes", upload.body.size()}};
    record.meta = json_text(meta);
    bool created = false;
    const DatasetRecord stored = store.put_dataset(record, &created);
    res.set_header("Location", "/v1/datasets/" + stored.id);
    log::info(created ? "dataset stored" : "dataset already stored",
              {{"request_id", t_context.request_id}, {"dataset_id", stored.id}, {"sha256", digest}});
    send_json(res, 201, dataset_json(stored));
  }

  json dataset_json(const DatasetRecord& d) {
    json body = json::parse(d.meta, nullptr, false);
    if (!body.is_object()) body = json::object();
    body["id"] = d.id;
    body["sha256"] = d.sha256;
    body["created_at"] = rfc3339(d.created_at);
    body["links"] = {{"self", "/v1/datasets/" + d.id}};
    return body;
  }

  void get_dataset(const httplib::Request& req, httplib::Response& res) {
    reject_unknown_params(query_map(req), {});
    const std::string id = req.matches[1];
    if (valid_id(id, "ds_")) {
      if (auto d = store.get_dataset(id); d && visible(d->owner)) {
        send_json(res, 200, dataset_json(*d));
        return;
      }
    }
    fail(404, "not-found", "Dataset not found", "no dataset with id '" + id + "'");
  }

  void get_report(const httplib::Request& req, httplib::Response& res) {
    reject_unknown_params(query_map(req), {});
    JobRecord job = load_job(req.matches[1]);
    if (auto live = jobs.live_progress(job.id)) job.progress = std::max(job.progress, *live);
    json result;
    if (job.state == JobState::kSucceeded) {
      if (auto text = store.get_result(job.id)) result = json::parse(*text, nullptr, false);
      if (result.is_discarded()) result = nullptr;
    }
    json error;
    if (!job.error.empty()) error = json::parse(job.error, nullptr, false);
    if (error.is_discarded()) error = nullptr;
    api::ReportJob page;
    page.id = job.id;
    page.title = "job " + job.id;
    page.status = to_string(job.state);
    page.attempt = job.attempt;
    page.created_at = rfc3339(job.created_at);
    page.status_href = "/v1/jobs/" + job.id;
    if (result.is_object()) {
      page.result_href = "/v1/jobs/" + job.id + "/result";
      page.model_href = "/v1/jobs/" + job.id + "/model";
    }
    res.status = 200;
    res.set_header("Content-Security-Policy", api::kReportContentSecurityPolicy);
    res.set_content(api::render_report(page, result, error, job.state == JobState::kSucceeded ? 1.0 : job.progress,
                                       job.state == JobState::kRunning ? api::stage_at(job.progress) : ""),
                    "text/html; charset=utf-8");
  }

  // The identified model alone, in the model JSON format (`--prior`, `loopid simulate`).
  void get_model(const httplib::Request& req, httplib::Response& res) {
    reject_unknown_params(query_map(req), {});
    const JobRecord job = load_job(req.matches[1]);
    json result;
    if (job.state == JobState::kSucceeded)
      if (auto text = store.get_result(job.id)) result = json::parse(*text, nullptr, false);
    if (!result.is_object() || !result.contains("model"))
      fail(409, "no-result", "No model", "job '" + job.id + "' is " + to_string(job.state) + ": no model yet");
    send_json(res, 200, result["model"]);
  }

  void readyz(httplib::Response& res) {
    if (jobs.draining()) {
      send_problem(res, 503, "draining", "Draining", "the server is shutting down");
      return;
    }
    if (!store.ping()) {
      send_problem(res, 503, "store-unavailable", "Store unavailable", "the job store does not answer");
      return;
    }
    send_json(res, 200, {{"status", "ready"}});
  }

  void metrics_page(httplib::Response& res) {
    std::map<std::string, std::int64_t> counts;
    for (const auto& [state, count] : store.count_by_state()) counts[to_string(state)] = count;
    res.status = 200;
    res.set_content(metrics.render(counts, jobs.options().queue_size, jobs.workers(), jobs.busy_workers()),
                    "text/plain; version=0.0.4; charset=utf-8");
  }

  void setup() {
    const std::size_t threads = static_cast<std::size_t>(std::max(2, config.http_threads));
    server.new_task_queue = [threads] { return new BoundedTaskQueue(threads, threads * 4); };
    server.set_socket_options([this](socket_t sock) {
      // SO_REUSEADDR only: cpp-httplib's default also sets SO_REUSEPORT,
      // which would let a second server bind a port that is in use.
      int yes = 1;
      ::setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
      listen_socket = sock;
    });
    // Responses go out as two writes (headers, body): without TCP_NODELAY
    // the second waits for the client's delayed ACK of the first (Nagle).
    // Set on the listening socket; accepted sockets inherit it.
    server.set_tcp_nodelay(true);
    server.set_read_timeout(config.read_timeout_s, 0);
    server.set_write_timeout(config.write_timeout_s, 0);
    server.set_keep_alive_max_count(static_cast<std::size_t>(config.keep_alive_max));
    server.set_keep_alive_timeout(config.keep_alive_timeout_s);
    server.set_payload_max_length(static_cast<std::size_t>(config.max_upload_bytes()));
    server.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) { return pre_routing(req, res); });
    server.set_expect_100_continue_handler(
        [this](const httplib::Request& req, httplib::Response& res) { return expect_continue(req, res); });
    server.set_post_routing_handler([this](const httplib::Request& req, httplib::Response& res) { post_routing(req, res); });
    server.set_error_handler(httplib::Server::HandlerWithResponse(
        [this](const httplib::Request& req, httplib::Response& res) { return on_error(req, res); }));
    server.set_exception_handler(
        [this](const httplib::Request& req, httplib::Response& res, std::exception_ptr ep) { on_exception(req, res, ep); });

    server.Get("/livez", [](const httplib::Request&, httplib::Response& res) { send_json(res, 200, {{"status", "alive"}}); });
    server.Get("/readyz", [this](const httplib::Request&, httplib::Response& res) { readyz(res); });
    server.Get("/metrics", [this](const httplib::Request&, httplib::Response& res) { metrics_page(res); });
    server.Get("/v1/openapi.yaml", [](const httplib::Request&, httplib::Response& res) {
      res.status = 200;
      res.set_content(openapi_document(), "application/yaml");
    });
    server.Post("/v1/jobs", wrap_upload([this](const httplib::Request& q, const Upload& u, httplib::Response& s) {
      post_job(q, u, s);
    }));
    server.Get("/v1/jobs", wrap([this](const httplib::Request& q, httplib::Response& s) { list_jobs(q, s); }));
    server.Get(R"(/v1/jobs/([^/]+))", wrap([this](const httplib::Request& q, httplib::Response& s) { get_job(q, s); }));
    server.Delete(R"(/v1/jobs/([^/]+))", wrap([this](const httplib::Request& q, httplib::Response& s) { delete_job(q, s); }));
    server.Get(R"(/v1/jobs/([^/]+)/result)", wrap([this](const httplib::Request& q, httplib::Response& s) { get_result(q, s); }));
    server.Get(R"(/v1/jobs/([^/]+)/report)", wrap([this](const httplib::Request& q, httplib::Response& s) { get_report(q, s); }));
    server.Get(R"(/v1/jobs/([^/]+)/model)", wrap([this](const httplib::Request& q, httplib::Response& s) { get_model(q, s); }));
    server.Post("/v1/datasets", wrap_upload([this](const httplib::Request& q, const Upload& u, httplib::Response& s) {
      post_dataset(q, u, s);
    }));
    server.Get(R"(/v1/datasets/([^/]+))", wrap([this](const httplib::Request& q, httplib::Response& s) { get_dataset(q, s); }));
  }
};

HttpApi::HttpApi(const ServerConfig& config, JobService& jobs, JobStore& store, Metrics& metrics, const ApiKeys& keys)
    : impl_(std::make_unique<Impl>(config, jobs, store, metrics, keys)) {}

HttpApi::~HttpApi() = default;

int HttpApi::bind(std::string* error) {
  const auto& c = impl_->config;
  int port = -1;
  if (c.port == 0) {
    port = impl_->server.bind_to_any_port(c.host);
  } else if (impl_->server.bind_to_port(c.host, c.port)) {
    port = c.port;
  }
  if (port > 0 && impl_->listen_socket != INVALID_SOCKET) {
    // cpp-httplib 0.11.4 listens with a backlog of 5, so a burst of clients
    // overflows the accept queue (dropped SYNs, resets). Listening again on
    // the bound socket raises the backlog (the kernel caps it at somaxconn).
    ::listen(impl_->listen_socket, 1024);
  }
  if (port <= 0) {
    if (error != nullptr) {
      *error = "cannot listen on " + c.host + ":" + std::to_string(c.port) +
               " (address in use, not available on this host, or not permitted)";
    }
    return -1;
  }
  return port;
}

bool HttpApi::serve() { return impl_->server.listen_after_bind(); }

void HttpApi::stop() { impl_->server.stop(); }

}  // namespace loopid::server
