#include "api/csv.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cstdint>
#include <cmath>
#include <cstring>
#include <exception>
#include <functional>
#include <limits>
#include <map>
#include <sstream>
#include <thread>
#include <unordered_map>

namespace loopid::api {

namespace {

/// Longest column name (bytes): names are echoed in errors and results.
constexpr std::size_t kMaxColumnName = 128;

constexpr const char* kDatasetTitle = "invalid dataset";
constexpr double kPi = 3.14159265358979323846;

std::string format_number(double v) {
  std::ostringstream os;
  os.precision(12);
  os << v;
  return os.str();
}

bool is_blank(char c) { return c == ' ' || c == '\t'; }

std::string_view trim(std::string_view s) {
  std::size_t b = 0, e = s.size();
  while (b < e && is_blank(s[b])) ++b;
  while (e > b && is_blank(s[e - 1])) --e;
  return s.substr(b, e - b);
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

enum class NumberStatus { kOk, kEmpty, kNotNumber, kNonFinite, kOutOfRange };

/// Parses a whole cell as a double (leading '+' allowed); no allocation.
NumberStatus parse_number(std::string_view s, double* out) {
  s = trim(s);
  if (s.empty()) return NumberStatus::kEmpty;
  const char* b = s.data();
  const char* e = b + s.size();
  if (*b == '+' && e - b > 1 && *(b + 1) != '-' && *(b + 1) != '+') ++b;
  const auto [p, ec] = std::from_chars(b, e, *out, std::chars_format::general);
  if (ec == std::errc::result_out_of_range && p == e) return NumberStatus::kOutOfRange;
  if (ec != std::errc() || p != e) return NumberStatus::kNotNumber;
  if (!std::isfinite(*out)) return NumberStatus::kNonFinite;
  return NumberStatus::kOk;
}

/// Reads the decimal digits at p into *m (m = 10·m + digit for each), eight
/// at a time where eight in a row are digits (one 64-bit load; the bytes are
/// checked and combined in parallel). Returns the end of the digits.
[[gnu::always_inline]] inline const char* read_digits(const char* p, const char* end, std::uint64_t* m) {
  std::uint64_t value = *m;
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
  while (end - p >= 8) {
    std::uint64_t v;
    std::memcpy(&v, p, 8);  // p[0] in the lowest byte
    // Every byte is '0'..'9' iff its high nibble is 3 and adding 6 keeps it 3.
    if (((v & 0xF0F0F0F0F0F0F0F0ULL) | (((v + 0x0606060606060606ULL) & 0xF0F0F0F0F0F0F0F0ULL) >> 4)) !=
        0x3333333333333333ULL)
      break;
    v -= 0x3030303030303030ULL;
    v = (v * 10 + (v >> 8)) & 0x00FF00FF00FF00FFULL;              // 4 two-digit numbers
    v = (v * 100 + (v >> 16)) & 0x0000FFFF0000FFFFULL;            // 2 four-digit numbers
    v = (v * 10000 + (v >> 32)) & 0x00000000FFFFFFFFULL;          // the eight digits
    value = value * 100000000ULL + v;
    p += 8;
  }
#endif
  for (; p < end && static_cast<unsigned>(*p - '0') <= 9; ++p) value = value * 10 + static_cast<unsigned>(*p - '0');
  *m = value;
  return p;
}

/// Parses the decimal number starting at p (optional '-', digits, optional
/// '.' and digits, optional exponent) when it has at most 19 digits, an
/// integer mantissa m ≤ 2^53 and a decimal exponent e with |e| ≤ 22: then
/// m·10^e (or m / 10^−e) is one correctly rounded operation on exact doubles
/// (Clinger's fast path), the value std::from_chars returns. Returns the end
/// of the number, or nullptr for anything else (the caller then uses
/// std::from_chars).
const char* parse_simple_decimal(const char* p, const char* end, double* out) {
  static constexpr double kPow10[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                                      1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};
  const bool negative = p < end && *p == '-';
  if (negative) ++p;
  std::uint64_t m = 0;
  const char* const int_begin = p;
  p = read_digits(p, end, &m);
  const auto int_digits = p - int_begin;
  if (int_digits == 0) return nullptr;
  long digits = static_cast<long>(int_digits);
  int exponent = 0;
  if (p < end && *p == '.') {
    const char* const frac_begin = ++p;
    p = read_digits(p, end, &m);
    const auto frac_digits = p - frac_begin;
    if (frac_digits == 0) return nullptr;
    digits += static_cast<long>(frac_digits);
    exponent = -static_cast<int>(frac_digits);
  }
  if (digits > 19) return nullptr;  // m may have wrapped; from_chars decides
  if (p < end && (*p == 'e' || *p == 'E')) {
    ++p;
    const bool eneg = p < end && *p == '-';
    if (p < end && (*p == '-' || *p == '+')) ++p;
    int e = 0, e_digits = 0;
    for (; p < end && static_cast<unsigned>(*p - '0') <= 9; ++p, ++e_digits) {
      e = e * 10 + (*p - '0');
      if (e > 400) return nullptr;
    }
    if (e_digits == 0) return nullptr;
    exponent += eneg ? -e : e;
  }
  if (m > (std::uint64_t{1} << 53) || exponent < -22 || exponent > 22) return nullptr;
  const double v = static_cast<double>(m);
  const double r = exponent >= 0 ? v * kPow10[exponent] : v / kPow10[-exponent];
  *out = negative ? -r : r;
  return p;
}

/// Splits one line into cells (comma separated, optional double quotes with
/// "" as an escaped quote). Calls on_cell(index, content, quoted); returns
/// the number of cells. On a malformed quote calls on_error(index, message).
template <class OnCell, class OnError>
int for_each_cell(std::string_view line, OnCell&& on_cell, OnError&& on_error) {
  const std::size_t n = line.size();
  std::size_t i = 0;
  int index = 0;
  while (true) {
    while (i < n && is_blank(line[i])) ++i;
    std::string_view cell;
    bool quoted = false;
    if (i < n && line[i] == '"') {
      quoted = true;
      const std::size_t start = ++i;
      std::size_t close = std::string_view::npos;
      while (i < n) {
        if (line[i] == '"') {
          if (i + 1 < n && line[i + 1] == '"') {
            i += 2;
            continue;
          }
          close = i;
          break;
        }
        ++i;
      }
      if (close == std::string_view::npos) on_error(index, "unterminated double quote");
      cell = line.substr(start, close - start);
      i = close == std::string_view::npos ? n : close + 1;  // (unterminated: the rest is the cell)
      while (i < n && is_blank(line[i])) ++i;
      if (i < n && line[i] != ',') on_error(index, "unexpected text after a closing double quote");
    } else {
      const std::size_t start = i;
      const void* hit = i < n ? std::memchr(line.data() + i, ',', n - i) : nullptr;
      const std::size_t comma = hit ? static_cast<std::size_t>(static_cast<const char*>(hit) - line.data()) : n;
      cell = trim(line.substr(start, comma - start));
      i = comma;
    }
    on_cell(index, cell, quoted);
    ++index;
    if (i >= n) break;
    ++i;  // the comma
  }
  return index;
}

std::string unescape_quotes(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size(); ++i) {
    out.push_back(s[i]);
    if (s[i] == '"' && i + 1 < s.size() && s[i + 1] == '"') ++i;
  }
  return out;
}

/// Iterates physical lines ('\n' separated, trailing '\r' removed), calling
/// fn(line_number, line) for lines that are not blank and not `#` comments.
/// fn returns false to stop. Lines are numbered from `first_line`; a UTF-8 BOM
/// is skipped when `at_file_start`. Returns the number of the last line seen.
template <class Fn>
long for_each_line(std::string_view text, Fn&& fn, long first_line = 1, bool at_file_start = true) {
  std::size_t pos = 0;
  long line_no = first_line - 1;
  if (at_file_start && text.size() >= 3 && static_cast<unsigned char>(text[0]) == 0xEF &&
      static_cast<unsigned char>(text[1]) == 0xBB && static_cast<unsigned char>(text[2]) == 0xBF)
    pos = 3;
  while (pos < text.size()) {
    ++line_no;
    const void* hit = std::memchr(text.data() + pos, '\n', text.size() - pos);
    const std::size_t end = hit ? static_cast<std::size_t>(static_cast<const char*>(hit) - text.data()) : text.size();
    std::string_view line = text.substr(pos, end - pos);
    pos = end + 1;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    std::size_t first = 0;
    while (first < line.size() && is_blank(line[first])) ++first;
    if (first == line.size() || line[first] == '#') continue;
    if (!fn(line_no, line)) return line_no;
  }
  return line_no;
}

/// Physical line of each data row, stored as runs of consecutive lines
/// (one entry for a file without comment or blank lines between rows).
class RowLines {
 public:
  void add(Eigen::Index row, long line) {
    if (runs_.empty() || runs_.back().second + (row - runs_.back().first) != line) runs_.emplace_back(row, line);
  }
  long line(Eigen::Index row) const {
    auto it = std::upper_bound(runs_.begin(), runs_.end(), row,
                               [](Eigen::Index r, const std::pair<Eigen::Index, long>& run) { return r < run.first; });
    if (it == runs_.begin()) return -1;
    --it;
    return it->second + static_cast<long>(row - it->first);
  }
  /// Appends `other` (rows and lines counted from its own start) after
  /// `rows` rows, its lines shifted by `line_offset`.
  void append(const RowLines& other, Eigen::Index rows, long line_offset) {
    for (const auto& [r, l] : other.runs_) add(r + rows, l + line_offset);
  }

 private:
  std::vector<std::pair<Eigen::Index, long>> runs_;  ///< (first row, its line)
};

/// A parsed numeric table with where each value came from.
struct Table {
  std::vector<std::string> names;
  Eigen::Index rows = 0;
  /// Column c of the file is row row_of[c] of blocks[block_of[c]] (channels ×
  /// rows, column-major: one row's values of a block are contiguous). The CSV
  /// reader of a dataset puts each role's columns in a block of their own, in
  /// the role's order, so the parsed values are the dataset's matrices; by
  /// default all columns form one block.
  std::vector<Eigen::MatrixXd> blocks;
  std::vector<int> block_of, row_of;
  bool csv = true;
  std::string source;          ///< ErrorDetail::source
  long header_line = 1;
  RowLines row_lines;           ///< CSV: physical line of each row
  std::string json_field;       ///< JSON: path of the dataset object
  bool json_has_time_field = false;

  int cols() const { return static_cast<int>(names.size()); }
  double at(Eigen::Index r, int c) const { return blocks[block_of[c]](row_of[c], r); }
  /// All columns in one block, in file order.
  void single_block() {
    block_of.assign(names.size(), 0);
    row_of.resize(names.size());
    for (std::size_t c = 0; c < names.size(); ++c) row_of[c] = static_cast<int>(c);
    blocks.assign(1, Eigen::MatrixXd(cols(), 0));
  }

  ErrorDetail header(int col, std::string message) const {
    ErrorDetail d;
    d.source = source;
    d.message = std::move(message);
    if (csv) {
      d.line = header_line;
      d.column = col + 1;
      d.field = names[col];
    } else {
      d.field = json_field + ".signals." + names[col];
    }
    return d;
  }
  ErrorDetail cell(Eigen::Index row, int col, std::string message) const {
    ErrorDetail d;
    d.source = source;
    d.message = std::move(message);
    if (csv) {
      d.line = row_lines.line(row);
      d.column = col + 1;
      d.field = names[col];
    } else {
      d.field = json_field + ".signals." + names[col] + "[" + std::to_string(row) + "]";
    }
    return d;
  }
  ErrorDetail whole(std::string message, std::string field = "") const {
    ErrorDetail d;
    d.source = source;
    d.message = std::move(message);
    d.field = field.empty() ? (csv ? std::string() : json_field) : std::move(field);
    if (csv && field.empty()) d.line = header_line;
    return d;
  }
};

[[noreturn]] void fail(ErrorDetail d, const char* title = kDatasetTitle, int status = 400) {
  throw InputError(title, {std::move(d)}, status);
}

ErrorDetail plain(std::string field, std::string message, std::string source = "") {
  ErrorDetail d;
  d.field = std::move(field);
  d.message = std::move(message);
  d.source = std::move(source);
  return d;
}

const char* number_problem(NumberStatus s) {
  switch (s) {
    case NumberStatus::kEmpty: return "empty cell";
    case NumberStatus::kNotNumber: return "non-numeric cell";
    case NumberStatus::kNonFinite: return "NaN or Inf";
    case NumberStatus::kOutOfRange: return "number out of range";
    case NumberStatus::kOk: break;
  }
  return "";
}

/// Data rows of one line-aligned piece of a CSV body.
struct RowChunk {
  Eigen::Index rows = 0;
  RowLines lines;              ///< rows counted from the chunk's start
  long last_line = 0;          ///< number of the chunk's last physical line
};

/// Where one column's values go: value of row r at base[r · stride].
struct ColumnSink {
  double* base;
  Eigen::Index stride;
};

/// Parses one data row at p with `ncols` plain numeric cells (blanks around
/// them allowed) into row `row` of `sinks`, ending at a line end ("\n",
/// "\r\n" or the end of the text). Returns the start of the next line, or
/// nullptr when the row is anything else (a comment, a blank line, a quote,
/// a bad or missing cell): the general path then handles that line.
inline const char* parse_plain_row(const char* p, const char* const end, const int ncols, const ColumnSink* sinks,
                                   const Eigen::Index row) {
  for (int col = 0; col < ncols; ++col) {
    while (p < end && is_blank(*p)) ++p;
    if (p < end && *p == '+' && p + 1 < end && p[1] != '-' && p[1] != '+') ++p;
    double* const dst = sinks[col].base + row * sinks[col].stride;
    const char* stop = parse_simple_decimal(p, end, dst);
    if (stop == nullptr) {
      double v = 0.0;
      const auto [q, ec] = std::from_chars(p, end, v, std::chars_format::general);
      if (ec != std::errc() || q == p || !std::isfinite(v)) return nullptr;
      *dst = v;
      stop = q;
    }
    p = stop;
    while (p < end && is_blank(*p)) ++p;
    if (col + 1 < ncols) {
      if (p >= end || *p != ',') return nullptr;
      ++p;
    }
  }
  if (p < end && *p == '\r') ++p;
  if (p == end) return p;
  return *p == '\n' ? p + 1 : nullptr;
}

/// Parses the data rows of `body` (whole lines; its first line is number
/// `first_line`) against the header in `table`, into the table's blocks from
/// row `row0` on (they have room for one row per line). Throws InputError at
/// the first bad row, naming its line and column.
void parse_rows(std::string_view body, long first_line, Table* table_out, Eigen::Index row0, RowChunk* out) {
  const Table& table = *table_out;
  const int ncols = table.cols();
  const std::string& source = table.source;
  std::vector<ColumnSink> sinks(static_cast<std::size_t>(ncols));
  for (int c = 0; c < ncols; ++c) {
    Eigen::MatrixXd& block = table_out->blocks[static_cast<std::size_t>(table.block_of[c])];
    sinks[static_cast<std::size_t>(c)] = {block.data() + table.row_of[c] + row0 * block.rows(), block.rows()};
  }
  const char* p = body.data();
  const char* const end = p + body.size();
  long line_no = first_line;
  while (p < end) {
    // Fast path: plain numeric rows, one scan, cells parsed in place.
    if (const char* next = parse_plain_row(p, end, ncols, sinks.data(), out->rows)) {
      out->lines.add(out->rows, line_no);
      ++out->rows;
      ++line_no;
      p = next;
      continue;
    }
    // General path for this line: blank and comment lines are skipped,
    // quoted cells unescaped, and a bad row reported with its line and column.
    const void* hit = std::memchr(p, '\n', static_cast<std::size_t>(end - p));
    const char* const line_end = hit ? static_cast<const char*>(hit) : end;
    for_each_line(
        std::string_view(p, static_cast<std::size_t>(line_end - p)),
        [&](long, std::string_view line) {
          out->lines.add(out->rows, line_no);
          // A row with `fields` cells where the header has ncols; `column` is
          // the first one too many or missing.
          const auto ragged = [&](int fields, int column) {
            ErrorDetail d = plain("", "ragged row: " + std::to_string(fields) + " fields, the header has " +
                                          std::to_string(ncols),
                                  source);
            d.line = line_no;
            d.column = column;
            fail(d);
          };
          const int count = for_each_cell(
              line,
              [&](int index, std::string_view cell, bool) {
                if (index >= ncols) {
                  int total = index;
                  for_each_cell(line, [&](int i, std::string_view, bool) { total = i + 1; }, [](int, const char*) {});
                  ragged(total, ncols + 1);
                }
                double v = 0.0;
                const NumberStatus st = parse_number(cell, &v);
                if (st != NumberStatus::kOk) {
                  ErrorDetail d = plain(table.names[index],
                                        std::string(number_problem(st)) + " '" + excerpt(cell) + "' in column " +
                                            table.names[index],
                                        source);
                  d.line = line_no;
                  d.column = index + 1;
                  fail(d);
                }
                const ColumnSink& sink = sinks[static_cast<std::size_t>(index)];
                sink.base[out->rows * sink.stride] = v;
              },
              [&](int index, const char* message) {
                ErrorDetail d = plain(index < ncols ? table.names[index] : "", message, source);
                d.line = line_no;
                d.column = index + 1;
                fail(d);
              });
          if (count < ncols) ragged(count, count + 1);
          ++out->rows;
          return true;
        },
        line_no, false);
    ++line_no;
    p = hit ? line_end + 1 : end;
  }
  out->last_line = line_no - 1;
}

/// Number of '\n' in `text`: 16 bytes at a time into byte counters that
/// are emptied every 255 steps (a loop the compiler turns into vector
/// compares; std::count's 64-bit counter runs several times slower).
Eigen::Index count_newlines(std::string_view text) {
  constexpr std::size_t kLanes = 16, kSteps = 255;
  const auto* p = reinterpret_cast<const unsigned char*>(text.data());
  std::size_t left = text.size();
  Eigen::Index total = 0;
  while (left >= kLanes * kSteps) {
    unsigned char lanes[kLanes] = {};
    for (std::size_t step = 0; step < kSteps; ++step, p += kLanes)
      for (std::size_t l = 0; l < kLanes; ++l) lanes[l] = static_cast<unsigned char>(lanes[l] + (p[l] == '\n'));
    for (unsigned char c : lanes) total += c;
    left -= kLanes * kSteps;
  }
  for (; left > 0; --left, ++p) total += *p == '\n';
  return total;
}

/// Bodies from this size on are parsed on two threads.
constexpr std::size_t kParallelBodyBytes = std::size_t{1} << 20;

/// Reads the header and all numeric rows of a CSV text. A large body is cut
/// at the line end nearest its middle and the two halves are parsed on two
/// threads; the second half numbers its lines from 1 and is shifted by the
/// first half's line count afterwards. The first error in the file is the one
/// reported: an error in the first half wins, and an error in the second half
/// is found again by parsing that half with its true line numbers. `place`
/// (called once the header is read) lays out the table's blocks; by default
/// all columns form one block.
Table read_csv_table(std::string_view text, const std::string& source, int threads = 0,
                     const std::function<void(Table*)>& place = {}) {
  Table table;
  table.source = source;
  bool have_header = false;
  std::size_t body_start = text.size();
  for_each_line(text, [&](long line_no, std::string_view line) {
    table.header_line = line_no;
    for_each_cell(
        line,
        [&](int, std::string_view cell, bool quoted) {
          table.names.push_back(quoted ? unescape_quotes(cell) : std::string(trim(cell)));
        },
        [&](int index, const char* message) {
          ErrorDetail d = plain("", std::string("header: ") + message, source);
          d.line = line_no;
          d.column = index + 1;
          fail(d);
        });
    const int ncols = table.cols();
    std::unordered_map<std::string_view, int> first_column;
    for (int c = 0; c < ncols; ++c) {
      if (table.names[c].empty()) fail(table.header(c, "empty column name in the header"));
      if (table.names[c].size() > kMaxColumnName) {
        ErrorDetail d = plain("", "column name '" + excerpt(table.names[c]) + "' is longer than " +
                                      std::to_string(kMaxColumnName) + " bytes", source);
        d.line = line_no;
        d.column = c + 1;
        fail(d);
      }
      const auto [it, fresh] = first_column.emplace(table.names[c], c);
      if (!fresh)
        fail(table.header(c, "duplicated column name '" + table.names[c] + "' (also column " +
                                 std::to_string(it->second + 1) + ")"));
    }
    // The body starts after the header's line end (`line` views `text`).
    const std::size_t line_end = static_cast<std::size_t>(line.data() - text.data()) + line.size();
    const void* nl = std::memchr(text.data() + line_end, '\n', text.size() - line_end);
    body_start = nl ? static_cast<std::size_t>(static_cast<const char*>(nl) - text.data()) + 1 : text.size();
    have_header = true;
    return false;
  });
  if (!have_header) {
    bool blank = true;
    for (char c : text)
      if (!std::isspace(static_cast<unsigned char>(c))) blank = false;
    long lines = static_cast<long>(std::count(text.begin(), text.end(), '\n'));
    if (!text.empty() && text.back() != '\n') ++lines;
    ErrorDetail d = plain("", blank ? "empty file: no header row" : "no header row (only comments and blank lines)",
                          source);
    d.line = std::max(1L, lines);
    fail(d);
  }
  if (place) place(&table);
  else table.single_block();
  const std::string_view body = text.substr(body_start);
  const long first_line = table.header_line + 1;
  const unsigned hardware = std::max(1u, std::thread::hardware_concurrency());
  const bool two = body.size() >= kParallelBodyBytes && (threads == 0 ? hardware >= 2 : threads >= 2);
  std::size_t cut = body.size();
  if (two) {
    const void* nl = std::memchr(body.data() + body.size() / 2, '\n', body.size() - body.size() / 2);
    cut = nl ? static_cast<std::size_t>(static_cast<const char*>(nl) - body.data()) + 1 : body.size();
  }
  const auto lines_in = [](std::string_view piece) { return count_newlines(piece) + 1; };
  // Room for one row per line (exact without comment or blank lines); the
  // blocks are cut to the rows found at the end (a shrinking realloc).
  const auto allocate = [&](Eigen::Index rows) {
    for (Eigen::MatrixXd& block : table.blocks) block.resize(block.rows(), rows);
  };
  const auto finish = [&](Eigen::Index rows) {
    for (Eigen::MatrixXd& block : table.blocks) block.conservativeResize(block.rows(), rows);
    table.rows = rows;
  };
  if (!two || cut >= body.size()) {
    allocate(lines_in(body));
    RowChunk all;
    parse_rows(body, first_line, &table, 0, &all);
    finish(all.rows);
    table.row_lines = std::move(all.lines);
    return table;
  }
  // The second half is written from the first half's room on (its line
  // count, counted on the worker beside the second's) and moved up if the
  // first half had comment or blank lines.
  const std::string_view head = body.substr(0, cut), tail = body.substr(cut);
  Eigen::Index head_room = 0, tail_room = 0;
  {
    std::thread counter([&] { tail_room = lines_in(tail); });
    head_room = lines_in(head) - 1;  // the head ends at a line end
    counter.join();
  }
  allocate(head_room + tail_room);
  RowChunk first, second;
  std::exception_ptr second_error;
  std::thread worker([&] {
    try {
      parse_rows(tail, 1, &table, head_room, &second);
    } catch (...) {
      second_error = std::current_exception();
    }
  });
  try {
    parse_rows(head, first_line, &table, 0, &first);
  } catch (...) {
    worker.join();
    throw;
  }
  worker.join();
  if (second_error) {
    // Parse the second half again, numbered from the line after the first
    // half's last: the same error, at its line in the file.
    RowChunk again;
    parse_rows(tail, first.last_line + 1, &table, head_room, &again);
    std::rethrow_exception(second_error);  // not reached: the same rows fail again
  }
  if (first.rows < head_room)
    for (Eigen::MatrixXd& block : table.blocks)
      if (block.size() > 0)
        std::memmove(block.data() + first.rows * block.rows(), block.data() + head_room * block.rows(),
                     static_cast<std::size_t>(second.rows * block.rows()) * sizeof(double));
  finish(first.rows + second.rows);
  table.row_lines = std::move(first.lines);
  table.row_lines.append(second.lines, first.rows, first.last_line);
  return table;
}

enum class Role { kNone, kTime, kInput, kOutput, kReference, kFeedback };

bool starts_with(std::string_view s, std::string_view prefix) { return s.substr(0, prefix.size()) == prefix; }

Role role_by_prefix(const std::string& name) {
  const std::string n = lower(name);
  auto word_then_separator = [&](std::string_view w) {
    return starts_with(n, w) && (n.size() == w.size() || !std::isalnum(static_cast<unsigned char>(n[w.size()])));
  };
  if (word_then_separator("t") || word_then_separator("time")) return Role::kTime;
  if (starts_with(n, "uf")) return Role::kFeedback;
  if (starts_with(n, "u")) return Role::kInput;
  if (starts_with(n, "y")) return Role::kOutput;
  if (starts_with(n, "r")) return Role::kReference;
  return Role::kNone;
}

struct Roles {
  int time = -1;
  std::vector<int> inputs, outputs, references, feedback;
};

std::string join_names(const std::vector<std::string>& names) {
  std::string s;
  for (std::size_t i = 0; i < names.size(); ++i) {
    if (s.size() > 200) return s + ", ... (" + std::to_string(names.size()) + " columns)";
    s += (i ? ", " : "") + names[i];
  }
  return s;
}

Roles assign_roles(const Table& table, const std::optional<ColumnMap>& map) {
  Roles roles;
  std::vector<Role> assigned(table.names.size(), Role::kNone);
  auto find = [&](const std::string& name, const std::string& field) {
    for (int c = 0; c < table.cols(); ++c)
      if (table.names[c] == name) return c;
    fail(plain(field, "column '" + name + "' not found (columns: " + join_names(table.names) + ")", table.source));
  };
  auto take = [&](int c, Role role, const std::string& field) {
    if (assigned[c] != Role::kNone) fail(plain(field, "column '" + table.names[c] + "' is listed twice", table.source));
    assigned[c] = role;
  };
  const bool mapped = map.has_value() && !map->empty();
  if (mapped) {
    if (map->time && !map->time->empty()) {
      roles.time = find(*map->time, "columns.time");
      take(roles.time, Role::kTime, "columns.time");
    }
    auto list = [&](const std::optional<std::vector<std::string>>& names, const char* key, Role role,
                    std::vector<int>* out) {
      if (!names) return;
      for (std::size_t i = 0; i < names->size(); ++i) {
        const std::string field = std::string("columns.") + key + "[" + std::to_string(i) + "]";
        const int c = find((*names)[i], field);
        take(c, role, field);
        out->push_back(c);
      }
    };
    list(map->inputs, "inputs", Role::kInput, &roles.inputs);
    list(map->outputs, "outputs", Role::kOutput, &roles.outputs);
    list(map->references, "references", Role::kReference, &roles.references);
    list(map->feedback, "feedback", Role::kFeedback, &roles.feedback);
  }
  auto role_open = [&](Role role) {
    if (!mapped) return true;
    switch (role) {
      case Role::kTime: return !map->time.has_value();
      case Role::kInput: return !map->inputs.has_value();
      case Role::kOutput: return !map->outputs.has_value();
      case Role::kReference: return !map->references.has_value();
      case Role::kFeedback: return !map->feedback.has_value();
      case Role::kNone: break;
    }
    return false;
  };
  for (int c = 0; c < table.cols(); ++c) {
    if (assigned[c] != Role::kNone) continue;
    const Role role = role_by_prefix(table.names[c]);
    if (role == Role::kNone) {
      if (mapped) continue;  // columns outside the map are ignored
      fail(table.header(c, "unknown column role '" + table.names[c] +
                               "' (expected t, r*, u*, y* or uf*, or give \"columns\")"));
    }
    if (!role_open(role)) continue;
    assigned[c] = role;
    switch (role) {
      case Role::kTime:
        if (roles.time >= 0)
          fail(table.header(c, "second time column '" + table.names[c] + "' (also '" + table.names[roles.time] + "')"));
        roles.time = c;
        break;
      case Role::kInput: roles.inputs.push_back(c); break;
      case Role::kOutput: roles.outputs.push_back(c); break;
      case Role::kReference: roles.references.push_back(c); break;
      case Role::kFeedback: roles.feedback.push_back(c); break;
      case Role::kNone: break;
    }
  }
  return roles;
}

/// Lays out the blocks of a dataset's table by role: the time column, the
/// inputs, outputs, references and feedback signals (each in the role's
/// order, so build_dataset takes the blocks as they are), then the unused columns.
void place_by_role(Table* table, const Roles& roles) {
  const std::vector<int> time = roles.time >= 0 ? std::vector<int>{roles.time} : std::vector<int>{};
  const std::vector<const std::vector<int>*> groups = {&time, &roles.inputs, &roles.outputs, &roles.references,
                                                       &roles.feedback};
  const int C = table->cols();
  table->block_of.assign(static_cast<std::size_t>(C), -1);
  table->row_of.assign(static_cast<std::size_t>(C), 0);
  std::vector<int> rows(groups.size() + 1, 0);
  for (std::size_t b = 0; b < groups.size(); ++b)
    for (int c : *groups[b]) {
      table->block_of[static_cast<std::size_t>(c)] = static_cast<int>(b);
      table->row_of[static_cast<std::size_t>(c)] = rows[b]++;
    }
  for (int c = 0; c < C; ++c)
    if (table->block_of[static_cast<std::size_t>(c)] < 0) {
      table->block_of[static_cast<std::size_t>(c)] = static_cast<int>(groups.size());
      table->row_of[static_cast<std::size_t>(c)] = rows.back()++;
    }
  table->blocks.clear();
  for (int r : rows) table->blocks.emplace_back(r, 0);
}

/// The dataset of `table` with its column `roles`; takes the blocks of the
/// table that hold exactly one role's columns in order (place_by_role).
Dataset build_dataset(Table& table, const Roles& roles, const DatasetOptions& options, std::optional<double> own_dt,
                      std::optional<double> own_t0) {
  if (options.require_outputs && roles.outputs.empty())
    fail(table.whole("no output column (names starting with 'y', or columns.outputs)"));
  // docs/api.md: u = r + u_f, so r and u_f without u determine u.
  const bool derive_u =
      roles.inputs.empty() && !roles.references.empty() && roles.references.size() == roles.feedback.size();
  if (options.require_inputs && roles.inputs.empty() && !derive_u)
    fail(table.whole("no input column (names starting with 'u', or columns.inputs)"));
  const auto m = derive_u ? roles.references.size() : roles.inputs.size();
  if (!roles.references.empty() && roles.references.size() != m)
    fail(table.header(roles.references.front(), std::to_string(roles.references.size()) +
                                                    " reference column(s) but " + std::to_string(m) +
                                                    " input column(s): they must pair up"));
  if (!roles.feedback.empty() && roles.feedback.size() != m)
    fail(table.header(roles.feedback.front(), std::to_string(roles.feedback.size()) + " feedback column(s) but " +
                                                  std::to_string(m) + " input column(s): they must pair up"));
  const Eigen::Index N = table.rows;
  if (N < options.min_samples)
    fail(table.whole("too few samples: " + std::to_string(N) + " (at least " + std::to_string(options.min_samples) +
                     " needed)"));

  // Sample time.
  std::optional<double> given = options.dt;
  if (own_dt) {
    if (given && std::abs(*own_dt - *given) > options.time_tolerance * *given)
      fail(plain(table.json_field + ".dt",
                 "dt " + format_number(*own_dt) + " disagrees with the job's dt " + format_number(*given),
                 table.source));
    given = own_dt;
  }
  double dt = 0.0;
  double t0 = own_t0.value_or(0.0);
  if (roles.time >= 0) {
    const int tc = roles.time;
    if (N >= 2) {
      const double span = table.at(N - 1, tc) - table.at(0, tc);
      const double step = span / static_cast<double>(N - 1);
      double tmax = 0.0;
      for (Eigen::Index k = 0; k < N; ++k) tmax = std::max(tmax, std::abs(table.at(k, tc)));
      const double slack = 8.0 * std::numeric_limits<double>::epsilon() * tmax;
      for (Eigen::Index k = 1; k < N; ++k) {
        const double d = table.at(k, tc) - table.at(k - 1, tc);
        if (!(d > 0.0))
          fail(table.cell(k, tc, "time does not increase (t = " + format_number(table.at(k, tc)) +
                                     " after " + format_number(table.at(k - 1, tc)) + ")"));
        if (std::abs(d - step) > options.time_tolerance * step + slack)
          fail(table.cell(k, tc, "non-uniform time step " + format_number(d) + " s (mean step " +
                                     format_number(step) + " s; must be uniform within " +
                                     format_number(options.time_tolerance) +
                                     " relative; give dt and drop the time column to override)"));
      }
      dt = step;
      if (given && std::abs(dt - *given) > options.time_tolerance * *given)
        fail(plain(table.csv ? "dt" : table.json_field + ".dt",
                   "dt " + format_number(*given) + " disagrees with the time column " + table.names[tc] + " (step " +
                       format_number(dt) + " s)",
                   table.source));
    }
    if (given) dt = *given;
    t0 = table.at(0, tc);
  } else if (given) {
    dt = *given;
  }
  if (!(dt > 0.0) || !std::isfinite(dt))
    fail(plain(table.csv ? "dt" : table.json_field + ".dt",
               "no sample time: give a time column 't' or dt", table.source));

  // Excitation of the inputs.
  if (options.require_excitation) {
    for (int c : roles.inputs) {
      double lo = table.at(0, c), hi = lo;
      for (Eigen::Index k = 1; k < N; ++k) {
        const double v = table.at(k, c);
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
      if (hi - lo <= 1e-14 * std::max(std::abs(hi), std::abs(lo)))
        fail(table.header(c, "input " + table.names[c] + " is constant: no excitation"));
    }
  }

  Dataset data;
  data.dt = dt;
  data.t0 = t0;
  auto fill = [&](const std::vector<int>& cols, Eigen::MatrixXd* out, std::vector<std::string>* names) {
    const Eigen::Index rows = static_cast<Eigen::Index>(cols.size());
    names->clear();
    for (int c : cols) names->push_back(table.names[c]);
    if (rows > 0) {
      // A block holding exactly these columns in this order is the matrix.
      const int b = table.block_of[cols.front()];
      bool whole = table.blocks[static_cast<std::size_t>(b)].rows() == rows;
      for (Eigen::Index i = 0; i < rows && whole; ++i)
        whole = table.block_of[cols[static_cast<std::size_t>(i)]] == b && table.row_of[cols[static_cast<std::size_t>(i)]] == i;
      if (whole) {
        *out = std::move(table.blocks[static_cast<std::size_t>(b)]);
        return;
      }
    }
    out->resize(rows, N);
    for (Eigen::Index k = 0; k < N; ++k)
      for (Eigen::Index i = 0; i < rows; ++i) (*out)(i, k) = table.at(k, cols[static_cast<std::size_t>(i)]);
  };
  fill(roles.inputs, &data.u, &data.input_names);
  fill(roles.outputs, &data.y, &data.output_names);
  fill(roles.references, &data.r, &data.reference_names);
  fill(roles.feedback, &data.uf, &data.feedback_names);
  if (derive_u) {
    data.u = data.r + data.uf;
    data.input_names.clear();
    for (std::size_t i = 0; i < m; ++i) {
      data.input_names.push_back("u" + std::to_string(i + 1));
      const auto row = data.u.row(static_cast<Eigen::Index>(i));
      if (options.require_excitation && row.maxCoeff() - row.minCoeff() <= 1e-14 * row.cwiseAbs().maxCoeff())
        fail(table.header(roles.references[i], "input u" + std::to_string(i + 1) + " = " +
                                                   table.names[roles.references[i]] + " + " +
                                                   table.names[roles.feedback[i]] + " is constant: no excitation"));
    }
  }
  return data;
}

/// Natural order of signal names (u2 before u10).
bool natural_less(const std::string& a, const std::string& b) {
  std::size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) && std::isdigit(static_cast<unsigned char>(b[j]))) {
      std::size_t i2 = i, j2 = j;
      while (i2 < a.size() && std::isdigit(static_cast<unsigned char>(a[i2]))) ++i2;
      while (j2 < b.size() && std::isdigit(static_cast<unsigned char>(b[j2]))) ++j2;
      std::string_view da(a.data() + i, i2 - i), db(b.data() + j, j2 - j);
      while (da.size() > 1 && da.front() == '0') da.remove_prefix(1);
      while (db.size() > 1 && db.front() == '0') db.remove_prefix(1);
      if (da.size() != db.size()) return da.size() < db.size();
      if (da != db) return da < db;
      i = i2;
      j = j2;
    } else {
      if (a[i] != b[j]) return a[i] < b[j];
      ++i;
      ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

double positive_number(const nlohmann::json& j, const std::string& field) {
  if (!j.is_number()) fail(plain(field, "must be a number"));
  const double v = j.get<double>();
  if (!(v > 0.0) || !std::isfinite(v)) fail(plain(field, "must be a positive finite number"));
  return v;
}

std::vector<std::string> string_list(const nlohmann::json& j, const std::string& field) {
  if (!j.is_array()) fail(plain(field, "must be an array of column names"), "invalid columns");
  std::vector<std::string> out;
  for (std::size_t i = 0; i < j.size(); ++i) {
    if (!j[i].is_string()) fail(plain(field + "[" + std::to_string(i) + "]", "must be a string"), "invalid columns");
    out.push_back(j[i].get<std::string>());
  }
  return out;
}

}  // namespace

ColumnMap parse_column_map(const nlohmann::json& j, const std::string& field) {
  if (!j.is_object()) fail(plain(field, "must be an object"), "invalid columns");
  ColumnMap map;
  std::vector<ErrorDetail> unknown;
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string key = it.key();
    const std::string path = field + "." + key;
    if (key == "time") {
      if (it->is_null()) map.time = std::string();
      else if (it->is_string()) map.time = it->get<std::string>();
      else fail(plain(path, "must be a column name or null"), "invalid columns");
    } else if (key == "inputs") {
      map.inputs = string_list(*it, path);
    } else if (key == "outputs") {
      map.outputs = string_list(*it, path);
    } else if (key == "references") {
      map.references = string_list(*it, path);
    } else if (key == "feedback") {
      map.feedback = string_list(*it, path);
    } else {
      unknown.push_back(plain(path, "unknown field '" + key + "' (expected time, inputs, outputs, references, feedback)"));
    }
  }
  if (!unknown.empty()) throw InputError("invalid columns", unknown);
  return map;
}

nlohmann::json to_json(const ColumnMap& map) {
  nlohmann::json j = nlohmann::json::object();
  if (map.time) j["time"] = map.time->empty() ? nlohmann::json(nullptr) : nlohmann::json(*map.time);
  if (map.inputs) j["inputs"] = *map.inputs;
  if (map.outputs) j["outputs"] = *map.outputs;
  if (map.references) j["references"] = *map.references;
  if (map.feedback) j["feedback"] = *map.feedback;
  return j;
}

Dataset parse_csv_dataset(std::string_view text, const DatasetOptions& options) {
  // The roles are known from the header: the rows are parsed straight into
  // the dataset's matrices.
  Roles roles;
  Table table = read_csv_table(text, options.source, options.threads, [&](Table* t) {
    roles = assign_roles(*t, options.columns);
    place_by_role(t, roles);
  });
  return build_dataset(table, roles, options, std::nullopt, std::nullopt);
}

Dataset parse_json_dataset(const nlohmann::json& j, const DatasetOptions& options, const std::string& field) {
  if (!j.is_object()) fail(plain(field, "must be an object {\"dt\": .., \"signals\": {..}}", options.source));
  std::optional<double> dt, t0;
  const nlohmann::json* signals = nullptr;
  std::vector<ErrorDetail> unknown;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (it.key() == "dt") dt = positive_number(*it, field + ".dt");
    else if (it.key() == "t0") {
      if (!it->is_number()) fail(plain(field + ".t0", "must be a number", options.source));
      t0 = it->get<double>();
    } else if (it.key() == "signals") signals = &*it;
    else unknown.push_back(plain(field + "." + it.key(), "unknown field '" + it.key() + "' (expected dt, t0, signals)",
                                 options.source));
  }
  if (!unknown.empty()) throw InputError(kDatasetTitle, unknown);
  if (signals == nullptr) fail(plain(field + ".signals", "required", options.source));
  if (!signals->is_object() || signals->empty())
    fail(plain(field + ".signals", "must be a non-empty object of name: [numbers]", options.source));

  Table table;
  table.csv = false;
  table.source = options.source;
  table.json_field = field;
  for (auto it = signals->begin(); it != signals->end(); ++it) table.names.push_back(it.key());
  std::sort(table.names.begin(), table.names.end(), natural_less);
  const int C = table.cols();
  std::size_t N = 0;
  for (int c = 0; c < C; ++c) {
    const nlohmann::json& a = (*signals)[table.names[c]];
    const std::string path = field + ".signals." + table.names[c];
    if (!a.is_array()) fail(plain(path, "must be an array of numbers", options.source));
    if (c == 0) N = a.size();
    else if (a.size() != N)
      fail(plain(path, "has " + std::to_string(a.size()) + " samples, " + table.names[0] + " has " + std::to_string(N),
                 options.source));
  }
  const Roles roles = assign_roles(table, options.columns);
  table.rows = static_cast<Eigen::Index>(N);
  table.single_block();
  table.blocks.front().resize(C, table.rows);
  for (int c = 0; c < C; ++c) {
    const nlohmann::json& a = (*signals)[table.names[c]];
    for (std::size_t k = 0; k < N; ++k) {
      const nlohmann::json& v = a[k];
      if (!v.is_number()) fail(table.cell(static_cast<Eigen::Index>(k), c, "not a number"));
      const double x = v.get<double>();
      if (!std::isfinite(x)) fail(table.cell(static_cast<Eigen::Index>(k), c, "NaN or Inf"));
      table.blocks.front()(c, static_cast<Eigen::Index>(k)) = x;
    }
  }
  return build_dataset(table, roles, options, dt, t0);
}

Dataset parse_dataset_text(std::string_view text, const std::string& content_type, const DatasetOptions& options) {
  const std::string type = lower(content_type);
  bool json = type.find("json") != std::string::npos;
  if (!json && type.find("csv") == std::string::npos) {
    std::size_t i = 0;
    while (i < text.size() && std::isspace(static_cast<unsigned char>(text[i]))) ++i;
    json = i < text.size() && text[i] == '{';
  }
  if (json) return parse_json_dataset(parse_json_text(text, options.source), options, "dataset");
  return parse_csv_dataset(text, options);
}

FrequencyData parse_frf_csv(std::string_view text, double dt, const std::string& source) {
  if (!(dt > 0.0)) fail(plain("dt", "frequency-response data need dt > 0 (the fitted model is discrete)", source));
  const Table table = read_csv_table(text, source);
  int fcol = -1, wcol = -1;
  // (i, j) -> columns of the two parts; polar = mag_db/phase_deg.
  struct Parts {
    int a = -1, b = -1;
    bool polar = false;
  };
  std::map<std::pair<int, int>, Parts> entries;
  int q = 0, m = 0;
  for (int c = 0; c < table.cols(); ++c) {
    const std::string& name = table.names[c];
    const std::string n = lower(name);
    if (n == "f") {
      fcol = c;
      continue;
    }
    if (n == "w") {
      wcol = c;
      continue;
    }
    // G{i}{j}_part with single-digit indices, or G{i}_{j}_part.
    int i = 0, j = 0;
    std::size_t pos = 1;
    bool ok = n.size() > 3 && n[0] == 'g';
    auto read_int = [&](int* out) {
      std::size_t start = pos;
      while (pos < n.size() && std::isdigit(static_cast<unsigned char>(n[pos]))) ++pos;
      if (pos == start) return false;
      // An index of more than 6 digits is no channel of any dataset (and
      // would overflow int): the name is not a G{i}{j} column.
      if (pos - start > 6) return false;
      *out = std::stoi(n.substr(start, pos - start));
      return true;
    };
    if (ok) {
      const std::size_t under = n.find('_', 1);
      const std::string idx = n.substr(1, under == std::string::npos ? std::string::npos : under - 1);
      if (idx.size() == 2 && std::isdigit(static_cast<unsigned char>(idx[0])) &&
          std::isdigit(static_cast<unsigned char>(idx[1]))) {
        i = idx[0] - '0';
        j = idx[1] - '0';
        pos = 3;
      } else {
        ok = read_int(&i) && pos < n.size() && n[pos] == '_' && (++pos, read_int(&j));
      }
    }
    std::string part;
    if (ok && pos < n.size() && n[pos] == '_') part = n.substr(pos + 1);
    ok = ok && i >= 1 && j >= 1 && (part == "re" || part == "im" || part == "mag_db" || part == "phase_deg");
    if (!ok)
      fail(table.header(c, "unknown column '" + name + "' (expected f, w, G{i}{j}_re/_im or G{i}{j}_mag_db/_phase_deg)"));
    Parts& p = entries[{i, j}];
    const bool polar = part == "mag_db" || part == "phase_deg";
    if ((p.a >= 0 || p.b >= 0) && p.polar != polar)
      fail(table.header(c, "G" + std::to_string(i) + std::to_string(j) + " mixes re/im and mag_db/phase_deg"));
    p.polar = polar;
    int& slot = (part == "re" || part == "mag_db") ? p.a : p.b;
    slot = c;
    q = std::max(q, i);
    m = std::max(m, j);
  }
  if (fcol < 0) fail(table.whole("no frequency column 'f'"));
  if (entries.empty()) fail(table.whole("no response columns G{i}{j}_re/_im"));
  for (int i = 1; i <= q; ++i)
    for (int j = 1; j <= m; ++j) {
      const auto it = entries.find({i, j});
      const std::string g = "G" + std::to_string(i) + std::to_string(j);
      if (it == entries.end() || it->second.a < 0 || it->second.b < 0)
        fail(table.whole("missing column(s) of " + g + " (need both parts for every output/input pair)"));
    }
  const Eigen::Index K = table.rows;
  if (K < 2) fail(table.whole("too few frequencies: " + std::to_string(K)));
  const double nyquist = 0.5 / dt;
  FrequencyData frf;
  frf.dt = dt;
  frf.f.resize(K);
  if (wcol >= 0) frf.w.resize(K);
  frf.G.assign(static_cast<std::size_t>(K), Eigen::MatrixXcd::Zero(q, m));
  for (Eigen::Index k = 0; k < K; ++k) {
    const double f = table.at(k, fcol);
    if (f < 0.0) fail(table.cell(k, fcol, "negative frequency"));
    if (k > 0 && !(f > table.at(k - 1, fcol))) fail(table.cell(k, fcol, "frequencies must increase"));
    if (f >= nyquist)
      fail(table.cell(k, fcol, "frequency " + format_number(f) + " Hz is not below the Nyquist frequency " +
                                   format_number(nyquist) + " Hz of dt"));
    frf.f(k) = f;
    if (wcol >= 0) {
      const double w = table.at(k, wcol);
      if (w < 0.0) fail(table.cell(k, wcol, "negative weight"));
      frf.w(k) = w;
    }
    for (const auto& [ij, p] : entries) {
      const double a = table.at(k, p.a), b = table.at(k, p.b);
      std::complex<double> g;
      if (p.polar) g = std::polar(std::pow(10.0, a / 20.0), b * kPi / 180.0);
      else g = {a, b};
      frf.G[static_cast<std::size_t>(k)](ij.first - 1, ij.second - 1) = g;
    }
  }
  return frf;
}

nlohmann::json dataset_summary(const Dataset& data) {
  nlohmann::json j;
  j["samples"] = data.samples();
  j["dt"] = data.dt;
  j["t0"] = data.t0;
  j["inputs"] = data.input_names;
  j["outputs"] = data.output_names;
  j["references"] = data.reference_names;
  j["feedback"] = data.feedback_names;
  return j;
}

}  // namespace loopid::api
