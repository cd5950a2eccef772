#include "calmon/replay.hpp"

#include "calmon/memory.hpp"

#define CSV_IO_NO_THREAD
#include <csv.h>

#include <array>
#include <bit>
#include <cerrno>
#include <cstring>
#include <pthread.h>  // pthread_setname_np
#include <unistd.h>
#include <condition_variable>
#include <deque>
#include <exception>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <type_traits>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <algorithm>
#include <numbers>
#include <string>
#include <sstream>
#include <tuple>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
using Reader13 = io::CSVReader<13, io::trim_chars<' ', '\t'>, io::double_quote_escape<',', '"'>>;

[[noreturn]] void fail(const std::filesystem::path& f, unsigned line, std::string_view column,
                       const std::string& msg) {
  std::ostringstream os;
  os << f.string() << ':' << line << ": column '" << column << "': " << msg;
  throw ReplayError(os.str());
}

// The CSV library's errors carry the line (or -1 when it could not tell, as for binary junk).
// The CSV library reads a file through a 48 MB buffer of its own, 32 MB of it at once when the
// file is opened (blocks of 16 MB): with 4 KiB pages, 8,000 page faults before the first row,
// which took 82 ms of returns.csv's opening and 44 ms of an 18 MB ins.csv's on the 2-core test
// machine (strace), on the calling thread before anything else could start. This source reads as
// the library's own does (unbuffered fread), asking first for huge pages on the part of the
// buffer about to be written: the buffer is untouched until that first read, so the advice
// applies to its first writing (advise_huge_pages; a hint, the bytes read are the same).
class HugePageFileSource final : public io::ByteSourceBase {
 public:
  // Opens `name` as the library would, with the library's error when it cannot.
  static std::unique_ptr<io::ByteSourceBase> open(const std::string& name) {
    FILE* f = std::fopen(name.c_str(), "rb");
    if (f == nullptr) {
      const int e = errno;
      io::error::can_not_open_file err;
      err.set_errno(e);
      err.set_file_name(name.c_str());
      throw err;
    }
    return std::unique_ptr<io::ByteSourceBase>(new HugePageFileSource(f));
  }
  HugePageFileSource(const HugePageFileSource&) = delete;
  HugePageFileSource& operator=(const HugePageFileSource&) = delete;
  ~HugePageFileSource() override { std::fclose(file_); }
  int read(char* buffer, int size) override {
    advise_huge_pages(buffer, static_cast<std::size_t>(size));
    return static_cast<int>(std::fread(buffer, 1, static_cast<std::size_t>(size), file_));
  }

 private:
  explicit HugePageFileSource(FILE* f) : file_(f) { std::setvbuf(file_, nullptr, _IONBF, 0); }
  FILE* file_;
};

[[noreturn]] void rethrow_csv(const std::filesystem::path& f, const io::error::base& e) {
  if (const auto* wl = dynamic_cast<const io::error::with_file_line*>(&e); wl != nullptr && wl->file_line < 0) {
    throw ReplayError(f.string() + ": not a readable CSV file (binary data, or an unterminated quote): " +
                      std::string(e.what()).substr(0, std::string(e.what()).find(" in line")));
  }
  throw ReplayError(f.string() + ": " + e.what());
}

// A CSV stream's file and reader. The file is opened when the stream is made (a file that cannot
// be opened is said there, with the reason); the reader is made at the first read, on the thread
// that reads. Making it reads the file's first 32 MB into the library's fresh 48 MB buffer, and
// on the 2-core test machine the kernel's zeroing of those pages took up to 0.1 s of each CSV
// file's opening (perf): made with the stream, it was the caller's, before anything else could
// start; made here, the streamed batch's reading thread (PrefetchingReturnStream) spends it while
// its preparing thread makes the INS file's (StreamingPreparation). A header without a required
// column is said at the first read.
template <class Reader>
class LazyCsvReader {
 public:
  explicit LazyCsvReader(const std::filesystem::path& file) : file_(file) {
    try {
      source_ = HugePageFileSource::open(file_.string());
    } catch (const io::error::base& e) {
      rethrow_csv(file_, e);
    }
  }
  // The reader, made at the first call after construction or close(); read_header(reader) reads
  // and checks its header.
  template <class ReadHeader>
  Reader& get(ReadHeader&& read_header) {
    if (!in_) {
      try {
        auto in = std::make_unique<Reader>(file_.string(), source_ ? std::move(source_) : HugePageFileSource::open(file_.string()));
        read_header(*in);
        in_ = std::move(in);
      } catch (const io::error::base& e) {
        rethrow_csv(file_, e);
      }
    }
    return *in_;
  }
  // The next get() opens the file again; the 48 MB buffer is freed here, before the next is taken.
  void close() {
    in_.reset();
    source_.reset();
  }

 private:
  std::filesystem::path file_;
  std::unique_ptr<io::ByteSourceBase> source_;  // opened, its reader not made yet
  std::unique_ptr<Reader> in_;
};

double number(const char* text, const std::filesystem::path& f, unsigned line, std::string_view col) {
  if (text == nullptr || *text == '\0') fail(f, line, col, "empty value");
  double v = 0.0;
  const char* end = text + std::char_traits<char>::length(text);
  const auto [p, ec] = std::from_chars(text, end, v);
  if (ec != std::errc() || p != end) fail(f, line, col, "'" + std::string(text) + "' is not a number");
  if (!std::isfinite(v)) fail(f, line, col, "'" + std::string(text) + "' is not finite");
  return v;
}

std::int64_t time_value(const char* text, const std::filesystem::path& f, unsigned line) {
  const auto t = parse_time_ns(text == nullptr ? "" : text);
  if (!t) fail(f, line, "time_s", "'" + std::string(text ? text : "") + "' is not a time in seconds");
  // No sample is valid beyond +-kMaxAbsTimeNs (return_sample_problem, ins_sample_problem): said
  // here with the line, not later (the fuzz harness found a return at 6.4e9 s read as valid).
  if (*t > kMaxAbsTimeNs || *t < -kMaxAbsTimeNs) {
    fail(f, line, "time_s", "'" + std::string(text) + "' is beyond +-4e9 s (126 years from the GPS epoch)");
  }
  return *t;
}

}  // namespace

std::optional<std::int64_t> parse_time_ns(std::string_view s) {
  if (s.empty()) return std::nullopt;
  bool negative = false;
  std::size_t i = 0;
  if (s[0] == '-' || s[0] == '+') {
    negative = s[0] == '-';
    i = 1;
  }
  std::int64_t whole = 0, frac = 0;
  int frac_digits = 0;
  bool any_digit = false, dot = false;
  for (; i < s.size(); ++i) {
    const char c = s[i];
    if (c >= '0' && c <= '9') {
      any_digit = true;
      if (!dot) {
        whole = whole * 10 + (c - '0');
        if (whole > 9'000'000'000) return std::nullopt;  // beyond kMaxAbsTimeNs: never overflows int64
      } else if (frac_digits < 9) {
        frac = frac * 10 + (c - '0');
        ++frac_digits;
      } else if (frac_digits == 9) {
        // Round half up on the tenth decimal, ignore the rest.
        if (c >= '5') ++frac;
        ++frac_digits;
      }
    } else if (c == '.' && !dot) {
      dot = true;
    } else if (c == 'e' || c == 'E') {
      // Exponent form: through double, to the nanosecond only where double allows.
      double v = 0.0;
      const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
      if (ec != std::errc() || p != s.data() + s.size() || !std::isfinite(v) || std::abs(v) > 9e9) {
        return std::nullopt;
      }
      return static_cast<std::int64_t>(std::llround(v * 1e9));
    } else {
      return std::nullopt;
    }
  }
  if (!any_digit) return std::nullopt;
  for (int k = std::min(frac_digits, 9); k < 9; ++k) frac *= 10;
  const std::int64_t ns = whole * 1'000'000'000 + frac;
  return negative ? -ns : ns;
}

std::string format_time_s(std::int64_t t) {
  const bool neg = t < 0;
  const std::uint64_t a = neg ? static_cast<std::uint64_t>(-(t + 1)) + 1 : static_cast<std::uint64_t>(t);
  char buf[48];
  std::snprintf(buf, sizeof buf, "%s%llu.%09llu", neg ? "-" : "",
                static_cast<unsigned long long>(a / 1'000'000'000ULL),
                static_cast<unsigned long long>(a % 1'000'000'000ULL));
  return buf;
}

TimeSelection TimeSelection::widened(std::int64_t margin_ns) const {
  TimeSelection w;
  constexpr auto lo = std::numeric_limits<std::int64_t>::min(), hi = std::numeric_limits<std::int64_t>::max();
  w.from_ns = from_ns < lo + margin_ns ? lo : from_ns - margin_ns;
  w.to_ns = to_ns > hi - margin_ns ? hi : to_ns + margin_ns;
  return w;
}

struct InsCsvStream::Impl {
  std::filesystem::path file;
  InsDefaults defaults;
  TimeSelection select;
  LazyCsvReader<Reader13> csv{file};
  bool done = false;
  bool at_start = true;  // nothing read since it was opened: a rewind has nothing to do
  Reader13& reader() {
    return csv.get([&](Reader13& in) {
      in.read_header(io::ignore_extra_column | io::ignore_missing_column, "time_s", "latitude_deg",
                     "longitude_deg", "height_m", "roll_deg", "pitch_deg", "heading_deg",
                     "sigma_roll_deg", "sigma_pitch_deg", "sigma_heading_deg", "sigma_north_m",
                     "sigma_east_m", "sigma_down_m");
      for (const char* required : {"time_s", "latitude_deg", "longitude_deg", "height_m", "roll_deg",
                                   "pitch_deg", "heading_deg"}) {
        if (!in.has_column(required)) fail(file, 1, required, "missing from the header");
      }
    });
  }
  void restart() {
    csv.close();
    done = false;
    at_start = true;
  }
  // The next selected solution, or false at the end.
  bool next(InsSample& s) {
    std::array<char*, 13> f{};
    at_start = false;
    if (done) return false;
    Reader13& in = reader();
    try {
      while (!done) {
        if (!in.read_row(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], f[9], f[10], f[11], f[12])) {
          done = true;
          break;
        }
        const unsigned line = in.get_file_line();
        if (select.on_rows && (line & 0xFFFFu) == 0) select.on_rows(line);
        static constexpr std::array<std::string_view, 13> names = {
            "time_s", "latitude_deg", "longitude_deg", "height_m", "roll_deg", "pitch_deg", "heading_deg",
            "sigma_roll_deg", "sigma_pitch_deg", "sigma_heading_deg", "sigma_north_m", "sigma_east_m",
            "sigma_down_m"};
        // The physical bounds of ins_sample_problem (trajectory.hpp), per column, in the file's units.
        static constexpr std::array<std::pair<double, double>, 13> bounds = {{
            {0, 0}, {-90, 90}, {-360, 360}, {-1e4, 1e5}, {-180, 180}, {-90, 90}, {-720, 720},
            {0, 572.9}, {0, 572.9}, {0, 572.9}, {0, 1e4}, {0, 1e4}, {0, 1e4}}};
        auto num = [&](int k) {
          const auto i = static_cast<std::size_t>(k);
          const double v = number(f[i], file, line, names[i]);
          if (v < bounds[i].first || v > bounds[i].second) {
            char b[96];
            std::snprintf(b, sizeof b, "%.6g outside [%g, %g]", v, bounds[i].first, bounds[i].second);
            fail(file, line, names[i], b);
          }
          return v;
        };
        s = InsSample{};
        s.time_ns = time_value(f[0], file, line);
        s.position = {num(1) * kDeg, num(2) * kDeg, num(3)};
        s.roll_rad = num(4) * kDeg;
        s.pitch_rad = num(5) * kDeg;
        s.heading_rad = num(6) * kDeg;
        s.sigma_attitude_rad = defaults.sigma_attitude_rad;
        s.sigma_position_m = defaults.sigma_position_m;
        for (int k = 0; k < 3; ++k) {
          if (f[static_cast<std::size_t>(7 + k)] != nullptr) s.sigma_attitude_rad[k] = num(7 + k) * kDeg;
          if (f[static_cast<std::size_t>(10 + k)] != nullptr) s.sigma_position_m[k] = num(10 + k);
        }
        if (select.contains(s.time_ns)) return true;
      }
    } catch (const io::error::base& e) {
      rethrow_csv(file, e);
    }
    return false;
  }
};

InsCsvStream::InsCsvStream(std::filesystem::path file, const InsDefaults& defaults, TimeSelection select)
    : impl_(std::make_unique<Impl>(Impl{std::move(file), defaults, std::move(select)})) {}
InsCsvStream::~InsCsvStream() = default;
// At its start already (the first pass after construction): nothing to do, the file is open and
// its reader not made yet.
void InsCsvStream::rewind() {
  if (!impl_->at_start) impl_->restart();
}
std::size_t InsCsvStream::read(std::span<InsSample> out) {
  std::size_t n = 0;
  while (n < out.size() && impl_->next(out[n])) ++n;
  return n;
}

template <class Stream, class Sample>
std::vector<Sample> read_all(Stream& stream) {
  std::vector<Sample> out;
  std::vector<Sample> buf(4096);
  while (const std::size_t n = stream.read(buf)) out.insert(out.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
  return out;
}

std::vector<InsSample> read_ins_csv(const std::filesystem::path& file, const InsDefaults& d, const TimeSelection& select) {
  InsCsvStream stream(file, d, select);
  return read_all<InsCsvStream, InsSample>(stream);
}

namespace {
// What return_sample_problem refuses in the daemon is refused here with the line and column: a
// range must be positive (the file is a record of returns, not of pulses without one), a scan
// or beam angle within +-720 degrees.
double positive_range(const char* field, const std::filesystem::path& file, unsigned line, const char* column) {
  const double v = number(field, file, line, column);
  if (!(v > 0.0) || v > 1e9) fail(file, line, column, "expected a range in (0, 1e9] m");
  return v;
}
double scan_angle(const char* field, const std::filesystem::path& file, unsigned line, const char* column) {
  const double v = number(field, file, line, column);
  if (!(std::abs(v) <= 720.0)) fail(file, line, column, "expected an angle within +-720 degrees");
  return v * kDeg;
}
}  // namespace

using Reader4 = io::CSVReader<4, io::trim_chars<' ', '\t'>, io::double_quote_escape<',', '"'>>;

struct ReturnsCsvStream::Impl {
  std::filesystem::path file;
  TimeSelection select;
  LazyCsvReader<Reader4> csv{file};
  std::uint64_t inside = 0;
  bool done = false;
  bool at_start = true;  // nothing read since it was opened: a rewind has nothing to do
  Reader4& reader() {
    return csv.get([](Reader4& in) { in.read_header(io::ignore_extra_column, "time_s", "range_m", "scan_azimuth_deg", "flags"); });
  }
  void restart() {
    csv.close();
    inside = 0;
    done = false;
    at_start = true;
  }
  bool next(ReturnSample& s) {
    char *t = nullptr, *r = nullptr, *a = nullptr, *fl = nullptr;
    at_start = false;
    if (done) return false;
    Reader4& in = reader();
    try {
      while (!done) {
        if (!in.read_row(t, r, a, fl)) {
          done = true;
          break;
        }
        const unsigned line = in.get_file_line();
        if (select.on_rows && (line & 0xFFFFu) == 0) select.on_rows(line);
        s.time_ns = time_value(t, file, line);
        s.range_m = positive_range(r, file, line, "range_m");
        s.scan_angle_rad = scan_angle(a, file, line, "scan_azimuth_deg");
        const double flags = number(fl, file, line, "flags");
        if (flags < 0 || flags > 4294967295.0 || flags != std::floor(flags)) {
          fail(file, line, "flags", "expected an unsigned integer");
        }
        s.flags = static_cast<std::uint32_t>(flags);
        if (select.contains(s.time_ns) && inside++ % std::max<std::uint32_t>(select.keep_every, 1) == 0) return true;
      }
    } catch (const io::error::base& e) {
      rethrow_csv(file, e);
    }
    return false;
  }
};

ReturnsCsvStream::ReturnsCsvStream(std::filesystem::path file, TimeSelection select)
    : impl_(std::make_unique<Impl>(Impl{std::move(file), std::move(select)})) {}
ReturnsCsvStream::~ReturnsCsvStream() = default;
void ReturnsCsvStream::rewind() {
  if (!impl_->at_start) impl_->restart();  // as InsCsvStream::rewind
}
std::size_t ReturnsCsvStream::read(std::span<ReturnSample> out) {
  std::size_t n = 0;
  while (n < out.size() && impl_->next(out[n])) ++n;
  return n;
}

std::vector<ReturnSample> read_returns_csv(const std::filesystem::path& file, const TimeSelection& select) {
  ReturnsCsvStream stream(file, select);
  return read_all<ReturnsCsvStream, ReturnSample>(stream);
}

PingsFile read_pings_csv(const std::filesystem::path& file, const TimeSelection& select) {
  PingsFile out;
  std::uint64_t pings_inside = 0;
  bool keep_ping = false;
  try {
    io::CSVReader<6, io::trim_chars<' ', '\t'>, io::double_quote_escape<',', '"'>> in(file.string(), HugePageFileSource::open(file.string()));
    in.read_header(io::ignore_extra_column | io::ignore_missing_column, "time_s", "ping", "beam_angle_deg", "range_m",
                   "twtt_s", "flags");
    for (const char* col : {"time_s", "ping", "beam_angle_deg", "flags"}) {
      if (!in.has_column(col)) fail(file, 1, col, "missing column");
    }
    const bool ranges = in.has_column("range_m");
    if (!ranges && !in.has_column("twtt_s")) fail(file, 1, "range_m", "missing column (or give twtt_s)");
    char *t = nullptr, *pg = nullptr, *a = nullptr, *r = nullptr, *tw = nullptr, *fl = nullptr;
    double last_ping = -1.0;
    std::int64_t ping_time = 0;
    while (in.read_row(t, pg, a, r, tw, fl)) {
      const unsigned line = in.get_file_line();
      if (select.on_rows && (line & 0xFFFFu) == 0) select.on_rows(line);
      ReturnSample s;
      s.time_ns = time_value(t, file, line);
      const double ping = number(pg, file, line, "ping");
      if (ping < 0 || ping > 9e15 || ping != std::floor(ping)) fail(file, line, "ping", "expected a non-negative integer");
      if (ping == last_ping && s.time_ns != ping_time) {
        fail(file, line, "time_s", "a beam of ping " + std::string(pg) + " at another time than the ping's first beam");
      }
      if (ping != last_ping) {  // a new ping: kept whole or not at all
        keep_ping = select.contains(s.time_ns) && pings_inside++ % std::max<std::uint32_t>(select.keep_every, 1) == 0;
      }
      last_ping = ping;
      ping_time = s.time_ns;
      s.scan_angle_rad = scan_angle(a, file, line, "beam_angle_deg");
      if (ranges) {
        s.range_m = positive_range(r, file, line, "range_m");
      } else {
        const double twtt = number(tw, file, line, "twtt_s");
        if (!(twtt > 0.0 && twtt < 100.0)) fail(file, line, "twtt_s", "expected a time in (0, 100) s");
        if (keep_ping) out.twtt_s.push_back(twtt);
      }
      const double flags = number(fl, file, line, "flags");
      if (flags < 0 || flags > 4294967295.0 || flags != std::floor(flags)) {
        fail(file, line, "flags", "expected an unsigned integer");
      }
      s.flags = static_cast<std::uint32_t>(flags);
      if (keep_ping) out.beams.push_back(s);
    }
  } catch (const io::error::base& e) {
    rethrow_csv(file, e);
  }
  return out;
}

namespace {
// What is wrong with a profile's next sample, or nullopt: svp.csv's column and a CARIS file's
// name for the value, and why.
struct SvpSampleProblem {
  std::string_view column, name, why;
};
std::optional<SvpSampleProblem> svp_sample_problem(const SoundSpeedSample& s, const std::vector<SoundSpeedSample>& before) {
  if (!(s.speed_mps > 1000.0 && s.speed_mps < 2000.0)) return SvpSampleProblem{"sound_speed_mps", "sound speed", "expected 1000 to 2000 m/s"};
  if (!(s.depth_m > -100.0 && s.depth_m < 12000.0)) return SvpSampleProblem{"depth_m", "depth", "expected -100 to 12000 m"};
  if (!before.empty() && !(s.depth_m > before.back().depth_m)) {
    return SvpSampleProblem{"depth_m", "depth", "depths must increase (an upcast: keep the downcast)"};
  }
  return std::nullopt;
}

bool starts_caris(const std::string& line) { return line.rfind("[SVP_VERSION_", 0) == 0; }
// Whether a file's first line says CARIS SVP (otherwise --svp reads it as svp.csv).
bool is_caris_file(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  std::string first;
  return in && std::getline(in, first) && starts_caris(first);
}
}  // namespace

SoundSpeedProfile read_svp_csv(const std::filesystem::path& file) {
  std::vector<SoundSpeedSample> samples;
  try {
    io::CSVReader<2, io::trim_chars<' ', '\t'>, io::double_quote_escape<',', '"'>> in(file.string(), HugePageFileSource::open(file.string()));
    in.read_header(io::ignore_extra_column, "depth_m", "sound_speed_mps");
    char *d = nullptr, *c = nullptr;
    while (in.read_row(d, c)) {
      const unsigned line = in.get_file_line();
      SoundSpeedSample s{number(d, file, line, "depth_m"), number(c, file, line, "sound_speed_mps")};
      if (const auto p = svp_sample_problem(s, samples)) fail(file, line, p->column, std::string(p->why));
      samples.push_back(s);
    }
  } catch (const io::error::base& e) {
    rethrow_csv(file, e);
  }
  if (samples.empty()) throw ReplayError(file.string() + ": no sound-speed samples");
  return SoundSpeedProfile(std::move(samples));
}


namespace {
// A CARIS SVP file's casts: each Section line (its line number and text) and the samples below
// it, checked. Errors name the file and the line.
struct CarisCast {
  unsigned line = 0;
  std::string section;
  std::vector<SoundSpeedSample> samples;
};
std::vector<CarisCast> read_caris_casts(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw ReplayError(file.string() + ": cannot open");
  auto bad = [&](unsigned line, const std::string& why) {
    return ReplayError(file.string() + ":" + std::to_string(line) + ": " + why);
  };
  std::vector<CarisCast> casts;
  std::string line;
  unsigned n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.size() > 4096) throw bad(n, "a line of over 4096 characters: not a CARIS SVP file");
    if (n == 1) {
      if (!starts_caris(line)) throw bad(n, "expected [SVP_VERSION_1] or [SVP_VERSION_2], not a CARIS SVP file");
      continue;
    }
    if (n == 2) continue;  // the file's own name
    const std::size_t first = line.find_first_not_of(" \t");
    if (first == std::string::npos) continue;
    if (line.compare(first, 7, "Section") == 0) {
      const std::size_t last = line.find_last_not_of(" \t");
      casts.push_back({n, line.substr(first, std::min<std::size_t>(last + 1 - first, 80)), {}});
      continue;
    }
    if (casts.empty()) throw bad(n, "samples before the first Section line");
    // "depth speed", separated by spaces or tabs (CARIS writes no more columns in these files).
    std::istringstream fields(line);
    std::string d, c;
    fields >> d >> c;
    if (c.empty()) throw bad(n, "expected a depth and a sound speed, got '" + line.substr(0, 80) + "'");
    double depth = 0, speed = 0;
    for (auto [text, value, what] : {std::tuple{&d, &depth, "depth"}, std::tuple{&c, &speed, "sound speed"}}) {
      const char* b = text->data();
      const auto [p, ec] = std::from_chars(b, b + text->size(), *value);
      if (ec != std::errc() || p != b + text->size() || !std::isfinite(*value)) {
        throw bad(n, std::string(what) + " '" + text->substr(0, 40) + "' is not a number");
      }
    }
    const SoundSpeedSample s{depth, speed};
    auto& samples = casts.back().samples;
    if (const auto p = svp_sample_problem(s, samples)) throw bad(n, std::string(p->name) + ": " + std::string(p->why));
    samples.push_back(s);
  }
  if (n == 0) throw ReplayError(file.string() + ": empty, not a CARIS SVP file");
  for (std::size_t k = 0; k < casts.size(); ++k) {
    if (casts[k].samples.empty()) {
      throw ReplayError(file.string() + ":" + std::to_string(casts[k].line) + ": cast " + std::to_string(k + 1) +
                        " has no sound-speed samples");
    }
  }
  if (casts.empty()) throw ReplayError(file.string() + ": no sound-speed samples");
  return casts;
}

// The casts' Section lines, for an error: the first 20, and how many more.
std::string cast_list(const std::vector<CarisCast>& casts) {
  std::string list;
  constexpr std::size_t kListed = 20;
  for (std::size_t k = 0; k < casts.size() && k < kListed; ++k) {
    list += "\n  cast " + std::to_string(k + 1) + ", line " + std::to_string(casts[k].line) + ": " + casts[k].section;
  }
  if (casts.size() > kListed) list += "\n  and " + std::to_string(casts.size() - kListed) + " more";
  return list;
}
}  // namespace

SoundSpeedProfile read_caris_svp(const std::filesystem::path& file, int cast) {
  if (cast < 0) throw ReplayError(file.string() + ": cast " + std::to_string(cast) + ": casts count from 1");
  std::vector<CarisCast> casts = read_caris_casts(file);
  if ((cast == 0 && casts.size() > 1) || cast > static_cast<int>(casts.size())) {
    throw ReplayError(file.string() + ": " + std::to_string(casts.size()) + (casts.size() == 1 ? " cast" : " casts") +
                      (cast == 0 ? "; one profile was asked for: choose the cast (--svp-cast K), or let each ping take "
                                   "its cast by time (without --svp-cast; --svp-select)"
                                 : "; no cast " + std::to_string(cast)) +
                      cast_list(casts));
  }
  return SoundSpeedProfile(std::move(casts[static_cast<std::size_t>(std::max(cast, 1) - 1)].samples));
}

std::optional<std::int64_t> caris_section_utc_s(std::string_view section) {
  // "Section YYYY-DDD HH:MM:SS ...": the year, the day of the year, the time of day (UTC).
  std::istringstream f{std::string(section)};
  std::string word, date, clock;
  if (!(f >> word >> date >> clock) || word != "Section") return std::nullopt;
  int y = 0, doy = 0, h = 0, m = 0, sec = 0;
  char dash = 0, c1 = 0, c2 = 0;
  std::istringstream d(date), t(clock);
  if (!(d >> y >> dash >> doy) || dash != '-' || d.peek() != EOF) return std::nullopt;
  if (!(t >> h >> c1 >> m) || c1 != ':') return std::nullopt;
  if (t.peek() != EOF && (!(t >> c2 >> sec) || c2 != ':' || t.peek() != EOF)) return std::nullopt;
  using namespace std::chrono;
  if (y < 1980 || y > 2200 || doy < 1 || doy > (year{y}.is_leap() ? 366 : 365)) return std::nullopt;
  if (h < 0 || h > 23 || m < 0 || m > 59 || sec < 0 || sec > 59) return std::nullopt;
  const sys_days day = sys_days{year{y} / January / 1} + days{doy - 1};
  return static_cast<std::int64_t>(day.time_since_epoch().count()) * 86400 + h * 3600 + m * 60 + sec;
}

namespace {
constexpr std::int64_t kGpsEpochUnix = 315'964'800;  // 1980-01-06 00:00 UTC, in POSIX seconds

// The IERS list as tzdata installs it: "NTP seconds (from 1900) TAI-UTC" per line from 1972,
// comments after '#'. As (POSIX seconds from which, TAI - UTC), in time order.
std::vector<std::pair<std::int64_t, int>> leap_seconds_of(const std::filesystem::path& file) {
  constexpr std::int64_t kNtpToUnix = 2'208'988'800;
  std::ifstream in(file);
  if (!in) {
    throw ReplayError("cannot read the leap seconds (" + file.string() + ", Debian's tzdata) to turn UTC into GPS time");
  }
  std::vector<std::pair<std::int64_t, int>> table;
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream f(line);
    std::int64_t ntp = 0;
    int offset = 0;
    if (f >> ntp >> offset) table.emplace_back(ntp - kNtpToUnix, offset);
  }
  std::sort(table.begin(), table.end());
  if (table.empty()) throw ReplayError(file.string() + ": no leap second entries");
  return table;
}

std::int64_t gps_ns_from_utc(std::int64_t utc_s, const std::vector<std::pair<std::int64_t, int>>& table) {
  if (utc_s < kGpsEpochUnix) throw ReplayError("a UTC time before the GPS epoch (1980-01-06)");
  const auto after = std::upper_bound(table.begin(), table.end(), std::pair{utc_s, std::numeric_limits<int>::max()});
  if (after == table.begin()) throw ReplayError("no leap second entry before the time asked for");
  // GPS time runs 19 s behind TAI.
  return (utc_s - kGpsEpochUnix + (std::prev(after)->second - 19)) * 1'000'000'000;
}
}  // namespace

std::int64_t gps_ns_from_utc(std::int64_t utc_s, const std::filesystem::path& leap_seconds) {
  return gps_ns_from_utc(utc_s, leap_seconds_of(leap_seconds));
}

SoundSpeedCasts read_svp_casts(const std::filesystem::path& file, CastSelection selection,
                               const std::filesystem::path& leap_seconds) {
  if (!is_caris_file(file)) return SoundSpeedCasts(read_svp_csv(file));
  std::vector<CarisCast> casts = read_caris_casts(file);
  if (casts.size() == 1) {
    return SoundSpeedCasts({{0, SoundSpeedProfile(std::move(casts[0].samples)), casts[0].section}}, selection);
  }
  const auto leaps = leap_seconds_of(leap_seconds);
  std::vector<SoundSpeedCast> dated;
  for (std::size_t k = 0; k < casts.size(); ++k) {
    const auto utc = caris_section_utc_s(casts[k].section);
    if (!utc) {
      throw ReplayError(file.string() + ":" + std::to_string(casts[k].line) + ": '" + casts[k].section +
                        "': expected 'Section YYYY-DDD HH:MM:SS' (UTC); the casts are chosen by their times "
                        "(or choose one with --svp-cast K)");
    }
    try {
      dated.push_back({gps_ns_from_utc(*utc, leaps), SoundSpeedProfile(std::move(casts[k].samples)),
                       "cast " + std::to_string(k + 1) + " (" + casts[k].section + ")"});
    } catch (const ReplayError& e) {
      throw ReplayError(file.string() + ":" + std::to_string(casts[k].line) + ": " + e.what());
    }
  }
  // Two casts at one time: the later in the file is named (sorted by time, then by place).
  std::vector<std::size_t> order(dated.size());
  for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return dated[a].time_ns != dated[b].time_ns ? dated[a].time_ns < dated[b].time_ns : a < b;
  });
  for (std::size_t i = 1; i < order.size(); ++i) {
    const std::size_t j = order[i - 1], k = order[i];
    if (dated[j].time_ns == dated[k].time_ns) {
      throw ReplayError(file.string() + ":" + std::to_string(casts[k].line) + ": cast " + std::to_string(k + 1) +
                        " has the time of cast " + std::to_string(j + 1) + ": which one a ping takes is not decided" +
                        cast_list(casts));
    }
  }
  return SoundSpeedCasts(std::move(dated), selection);
}

SoundSpeedProfile read_svp(const std::filesystem::path& file, int cast) {
  if (is_caris_file(file)) return read_caris_svp(file, cast);
  if (cast > 1) throw ReplayError(file.string() + ": an svp.csv is one profile; no cast " + std::to_string(cast));
  return read_svp_csv(file);
}

namespace {
constexpr int kSbetFields = 17;
static_assert(std::endian::native == std::endian::little, "SBET reading assumes a little-endian host");
}  // namespace

std::int64_t sbet_offset_ns(double offset_s, std::optional<int> gps_week) {
  if (!std::isfinite(offset_s) || std::abs(offset_s) > 9e9) throw ReplayError("SBET time offset beyond +-9e9 s");
  if (gps_week && (*gps_week < 0 || *gps_week > 14000)) throw ReplayError("GPS week not in [0, 14000]");
  const double whole = std::floor(offset_s);  // exact: a double's integer part is a double
  const double fraction = offset_s - whole;    // exact (Sterbenz): in [0, 1)
  std::int64_t ns = static_cast<std::int64_t>(whole) * 1'000'000'000 + std::llround(fraction * 1e9);
  if (gps_week) ns += static_cast<std::int64_t>(*gps_week) * 604'800 * 1'000'000'000;
  return ns;
}

struct SbetStream::Impl {
  std::filesystem::path file;
  std::int64_t offset_ns;
  InsDefaults defaults;
  TimeSelection select;
  std::ifstream in;
  std::size_t n = 0;
  bool done = false;
  void open() {
    in = std::ifstream(file, std::ios::binary);
    if (!in) throw ReplayError(file.string() + ": cannot open");
    // A length that is not whole records is refused before any record is used: a replay
    // publishes as it reads, and half a file must not go out before the error (PDAL's
    // badfile.sbet, tests/data/real). A pipe has no size; its end is checked as it comes.
    constexpr std::uintmax_t kRecord = kSbetFields * sizeof(double);
    std::error_code ec;
    const std::uintmax_t bytes = std::filesystem::is_regular_file(file, ec) ? std::filesystem::file_size(file, ec) : 0;
    if (!ec && bytes % kRecord != 0) {
      throw ReplayError(file.string() + ": " + std::to_string(bytes) + " bytes is not a whole number of " + std::to_string(kRecord) +
                        "-byte SBET records (" + std::to_string(bytes / kRecord) + " and " + std::to_string(bytes % kRecord) +
                        " bytes over): truncated, or not an SBET");
    }
    n = 0;
    done = false;
  }
  bool next(InsSample& s) {
    std::array<double, kSbetFields> rec{};
    while (!done) {
      if (!in.read(reinterpret_cast<char*>(rec.data()), sizeof rec)) {
        done = true;
        if (in.gcount() != 0) {
          throw ReplayError(file.string() + ": truncated record after record " + std::to_string(n) +
                            " (an SBET record is 136 bytes)");
        }
        break;
      }
      ++n;
      for (double v : rec) {
        if (!std::isfinite(v)) {
          throw ReplayError(file.string() + ": record " + std::to_string(n) + ": non-finite value");
        }
      }
      s = InsSample{};
      // The record's time in nanoseconds plus the exact offset: a time of week (< 604800 s) keeps
      // a tenth of a nanosecond in the product; a file that holds absolute GPS seconds (about 1e9)
      // keeps what its doubles hold (about 240 ns), the offset adding nothing to that.
      if (!(std::abs(rec[0]) <= 9e9) || std::abs(static_cast<double>(offset_ns) * 1e-9 + rec[0]) > 9e9) {
        throw ReplayError(file.string() + ": record " + std::to_string(n) + ": time beyond +-9e9 s (time of week " +
                          std::to_string(rec[0]) + " s)");
      }
      s.time_ns = std::llround(rec[0] * 1e9) + offset_ns;
      s.position = {rec[1], rec[2], rec[3]};
      s.roll_rad = rec[7];
      s.pitch_rad = rec[8];
      s.heading_rad = rec[9] - rec[10];
      s.sigma_attitude_rad = defaults.sigma_attitude_rad;
      s.sigma_position_m = defaults.sigma_position_m;
      if (const char* why = ins_sample_problem(s)) {
        throw ReplayError(file.string() + ": record " + std::to_string(n) + " (byte " + std::to_string((n - 1) * sizeof rec) +
                          "): " + why + " (not an SBET: 17 little-endian float64 per record, angles in radians?)");
      }
      if (select.contains(s.time_ns)) return true;
    }
    return false;
  }
};

SbetStream::SbetStream(std::filesystem::path file, std::int64_t time_offset_ns, const InsDefaults& defaults,
                       TimeSelection select)
    : impl_(std::make_unique<Impl>()) {
  impl_->file = std::move(file);
  impl_->offset_ns = time_offset_ns;
  impl_->defaults = defaults;
  impl_->select = std::move(select);
  impl_->open();
}
SbetStream::~SbetStream() = default;
void SbetStream::rewind() { impl_->open(); }
std::size_t SbetStream::read(std::span<InsSample> out) {
  std::size_t n = 0;
  while (n < out.size() && impl_->next(out[n])) ++n;
  return n;
}

std::vector<InsSample> read_sbet(const std::filesystem::path& file, std::int64_t offset_ns,
                                 const InsDefaults& d, const TimeSelection& select) {
  SbetStream stream(file, offset_ns, d, select);
  return read_all<SbetStream, InsSample>(stream);
}

std::vector<InsSigmaEpoch> read_smrmsg(const std::filesystem::path& file, std::int64_t offset_ns) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw ReplayError(file.string() + ": cannot open");
  constexpr double kArcMinute = 3.14159265358979323846 / (180.0 * 60.0);
  std::vector<InsSigmaEpoch> out;
  std::array<double, 10> rec{};
  std::size_t n = 0;
  std::int64_t last = std::numeric_limits<std::int64_t>::min();
  while (in.read(reinterpret_cast<char*>(rec.data()), sizeof rec)) {
    ++n;
    auto bad = [&](const std::string& why) {
      return ReplayError(file.string() + ": record " + std::to_string(n) + " (byte " + std::to_string((n - 1) * sizeof rec) +
                         "): " + why + " (an smrmsg record is 10 little-endian float64: time, 6 RMS in m and m/s, 3 in arc minutes)");
    };
    // Within calmon's time range with the offset added (found by fuzz/fuzz_las.cpp: a time of
    // 9e9 s in week 13999 overflowed int64).
    if (!(std::abs(rec[0]) <= 9e9) || std::abs(static_cast<double>(offset_ns) * 1e-9 + rec[0]) > 3.9e9) {
      throw bad("time " + std::to_string(rec[0]) + " s is not a time");
    }
    for (std::size_t k = 1; k < rec.size(); ++k) {
      // An RMS is finite and non-negative; beyond 10 km or 600 arc minutes (10 degrees) it is not an INS's.
      const double limit = k <= 6 ? 1e4 : 600.0;
      if (!(rec[k] >= 0.0 && rec[k] <= limit)) throw bad("field " + std::to_string(k) + " = " + std::to_string(rec[k]));
    }
    InsSigmaEpoch e;
    e.time_ns = std::llround(rec[0] * 1e9) + offset_ns;
    if (e.time_ns <= last) throw bad("time does not increase");
    last = e.time_ns;
    e.sigma_position_m = {rec[1], rec[2], rec[3]};
    e.sigma_attitude_rad = Eigen::Vector3d(rec[7], rec[8], rec[9]) * kArcMinute;
    out.push_back(e);
  }
  if (in.gcount() != 0) {
    throw ReplayError(file.string() + ": truncated record after record " + std::to_string(n) + " (an smrmsg record is 80 bytes)");
  }
  if (out.empty()) throw ReplayError(file.string() + ": no records");
  return out;
}

std::size_t apply_ins_sigmas(std::span<InsSample> ins, const std::vector<InsSigmaEpoch>& sig) {
  std::size_t outside = 0;
  if (sig.empty()) return 0;
  for (InsSample& s : ins) {
    auto it = std::upper_bound(sig.begin(), sig.end(), s.time_ns,
                               [](std::int64_t t, const InsSigmaEpoch& e) { return t < e.time_ns; });
    const InsSigmaEpoch& e = it == sig.begin() ? sig.front() : *std::prev(it);
    if (s.time_ns < sig.front().time_ns - 10'000'000'000 || s.time_ns > sig.back().time_ns + 10'000'000'000) ++outside;
    s.sigma_attitude_rad = e.sigma_attitude_rad;
    s.sigma_position_m = e.sigma_position_m;
  }
  return outside;
}

std::size_t InsSigmaStream::read(std::span<InsSample> out) {
  const std::size_t n = inner_.read(out);
  if (n == 0) {
    outside_ = outside_pass_;  // a pass is complete
    outside_pass_ = 0;
    return 0;
  }
  outside_pass_ += apply_ins_sigmas(out.first(n), sigmas_);
  return n;
}

struct PrefetchingReturnStream::Impl {
  // Chunks read ahead and not yet handed over. With one, the reader stopped whenever the caller
  // was slow to take it, and a first batch pass (parser, preparation and adjustment on two
  // cores) left a fifth of both cores idle (perf, 10-minute sortie).
  static constexpr std::size_t kAhead = 3;
  struct Chunk {
    std::vector<ReturnSample> rows;
    std::size_t n = 0;
    std::exception_ptr error;  // of the read that ended the stream here
  };
  ReturnStream& inner;
  std::size_t chunk;
  std::mutex m;
  std::condition_variable cv;
  std::deque<Chunk> ready;               // filled by the reader thread, in order
  std::vector<std::vector<ReturnSample>> spare;  // buffers handed back
  std::size_t ready_at = 0;  // of ready.front(), handed over already (a read smaller than the chunk)
  bool end = false, stop = false;
  bool started = false;  // the reader runs (from the first read or rewind on)
  std::thread reader;
  Impl(ReturnStream& s, std::size_t c) : inner(s), chunk(std::max<std::size_t>(c, 1)) {}
  void start() {
    started = true;
    end = stop = false;
    ready_at = 0;
    for (Chunk& c : ready) spare.push_back(std::move(c.rows));
    ready.clear();
    reader = std::thread([this] {
      pthread_setname_np(pthread_self(), "calmon-read");  // for top -H and perf
      for (;;) {
        Chunk c;
        {
          std::unique_lock lock(m);
          cv.wait(lock, [&] { return ready.size() < kAhead || stop; });
          if (stop) return;
          if (!spare.empty()) {
            c.rows = std::move(spare.back());
            spare.pop_back();
          }
        }
        c.rows.resize(chunk);
        try {
          c.n = inner.read(c.rows);
        } catch (...) {
          c.error = std::current_exception();
        }
        const bool last = c.n == 0 || c.error;
        std::lock_guard lock(m);
        ready.push_back(std::move(c));
        cv.notify_all();
        if (last) return;
      }
    });
  }
  void halt() {
    {
      std::lock_guard lock(m);
      stop = true;
    }
    cv.notify_all();
    if (reader.joinable()) reader.join();
  }
};

// The reader starts with the first read or rewind, not here: started here, it would read (and
// a scratch stream below it write) chunks that the first pass's rewind throws away.
PrefetchingReturnStream::PrefetchingReturnStream(ReturnStream& inner, std::size_t chunk)
    : impl_(std::make_unique<Impl>(inner, chunk)) {}
PrefetchingReturnStream::~PrefetchingReturnStream() { impl_->halt(); }
void PrefetchingReturnStream::rewind() {
  impl_->halt();
  impl_->inner.rewind();
  impl_->start();
}
std::size_t PrefetchingReturnStream::read(std::span<ReturnSample> out) {
  // A chunk is handed over whole where `out` holds it (StreamingPreparation reads chunks of its
  // own size), or in parts over as many reads.
  Impl& p = *impl_;
  if (!p.started) p.start();
  std::unique_lock lock(p.m);
  if (p.end) return 0;
  p.cv.wait(lock, [&] { return !p.ready.empty(); });
  Impl::Chunk& c = p.ready.front();
  if (c.error) {
    p.end = true;
    std::rethrow_exception(c.error);
  }
  if (c.n == 0) {
    p.end = true;
    return 0;
  }
  const std::size_t n = std::min(out.size(), c.n - p.ready_at);
  std::copy_n(c.rows.begin() + static_cast<std::ptrdiff_t>(p.ready_at), n, out.begin());
  p.ready_at += n;
  if (p.ready_at == c.n) {
    // The reader fills this buffer again, on its own core: evicted, its writes go to memory
    // instead of taking each line back from this core (as the batch's chunks, run_pass).
    evict_from_cache(c.rows.data(), c.n * sizeof(ReturnSample));
    p.spare.push_back(std::move(c.rows));
    p.ready.pop_front();
    p.ready_at = 0;
    p.cv.notify_all();
  }
  return n;
}

namespace {

// The binary copy behind ScratchReturnStream and ScratchInsStream: the first pass of the inner
// stream is written to an unlinked file, later passes read it. Record(sample) and
// Record::sample() pack and unpack one sample as plain bytes.
template <class Sample, class Record, class Stream>
class ScratchCopy {
 public:
  ScratchCopy(Stream& inner, const std::filesystem::path& dir, const char* name, const char* what)
      : inner_(inner), what_(what) {
    std::string path = (dir / name).string();
    const int fd = mkstemp(path.data());
    if (fd < 0) {
      problem_ = "cannot create a scratch file in " + dir.string() + ": " + std::strerror(errno);
      return;
    }
    unlink(path.c_str());  // nothing is left behind, whatever happens to this process
    file_ = fdopen(fd, "w+b");
    if (file_ == nullptr) {
      close(fd);
      problem_ = "cannot open a scratch file in " + dir.string() + ": " + std::strerror(errno);
      return;
    }
    // Unbuffered: each write and read is one of buf_'s whole (page-aligned) blocks. Through
    // stdio's 4 KiB buffer the writes alternated 4 KiB and 124 KiB, so the page cache held the
    // file in small folios: with whole blocks a 192 MB copy was read again in half the time and
    // freed in half the time (a test program writing it both ways on the test machine's ext4).
    std::setvbuf(file_, nullptr, _IONBF, 0);
  }
  ScratchCopy(const ScratchCopy&) = delete;
  ScratchCopy& operator=(const ScratchCopy&) = delete;
  ~ScratchCopy() {
    if (file_ != nullptr) std::fclose(file_);
  }
  const std::string& problem() const { return problem_; }
  bool complete() const { return complete_; }
  std::uint64_t bytes() const { return bytes_; }

  void rewind() {
    if (complete_) {
      if (std::fseek(file_, 0, SEEK_SET) == 0) {
        replaying_ = true;
        return;
      }
      give_up(std::string("cannot rewind the scratch file: ") + std::strerror(errno));
    }
    inner_.rewind();
    // A first pass cut short: written again from the start. An empty file (the first pass
    // starting) is not truncated: ext4 takes a truncation to zero for a file about to be
    // rewritten and writes it to disk when it is closed (auto_da_alloc), which made the closing
    // of a 10-minute sortie's 192 MB copy take 0.12-0.15 s at the end of every calibration,
    // where it now takes 0.016-0.017 s (strace; that copy never reaches the disk).
    if (file_ != nullptr && bytes_ > 0) {
      if (std::fflush(file_) != 0 || ftruncate(fileno(file_), 0) != 0 || std::fseek(file_, 0, SEEK_SET) != 0) {
        give_up(std::string("cannot reset the scratch file: ") + std::strerror(errno));
      }
      bytes_ = 0;
    }
  }

  std::size_t read(std::span<Sample> out) {
    if (replaying_) {
      std::size_t n = 0;
      while (n < out.size()) {
        const std::size_t want = std::min(out.size() - n, buf_.size());
        const std::size_t got = std::fread(buf_.data(), sizeof(Record), want, file_);
        for (std::size_t i = 0; i < got; ++i) out[n + i] = buf_[i].sample();
        n += got;
        if (got < want) break;
      }
      if (n < out.size() && std::ferror(file_)) {
        throw ReplayError(std::string("reading the scratch file of the ") + what_ + ": " + std::strerror(errno));
      }
      return n;
    }
    const std::size_t n = inner_.read(out);
    if (file_ == nullptr) return n;
    if (n > 0) {
      for (std::size_t done = 0; done < n;) {
        const std::size_t m = std::min(n - done, buf_.size());
        for (std::size_t i = 0; i < m; ++i) buf_[i] = Record(out[done + i]);
        if (std::fwrite(buf_.data(), sizeof(Record), m, file_) != m) {
          give_up(std::string("writing the scratch file failed after ") + std::to_string(bytes_) + " bytes: " +
                  std::strerror(errno) + "; every pass reads the " + what_ + " again instead");
          return n;
        }
        bytes_ += m * sizeof(Record);
        done += m;
      }
    } else if (std::fflush(file_) != 0) {
      give_up(std::string("writing the scratch file failed at its end: ") + std::strerror(errno) +
              "; every pass reads the " + what_ + " again instead");
    } else {
      complete_ = true;
    }
    return n;
  }

 private:
  void give_up(const std::string& why) {
    problem_ = why;
    if (file_ != nullptr) std::fclose(file_);  // unlinked: its space is freed with it
    file_ = nullptr;
    complete_ = replaying_ = false;
    bytes_ = 0;
  }
  Stream& inner_;
  const char* what_;
  std::FILE* file_ = nullptr;
  std::string problem_;
  bool complete_ = false;   // the first pass was written whole
  bool replaying_ = false;  // this pass reads the file
  std::uint64_t bytes_ = 0;
  std::array<Record, 4096> buf_{};
};

// A return as 32 bytes: its time, range, scan angle and flags.
struct ReturnRecord {
  std::int64_t time_ns = 0;
  double range_m = 0.0, scan_angle_rad = 0.0;
  std::uint32_t flags = 0, unused = 0;
  ReturnRecord() = default;
  explicit ReturnRecord(const ReturnSample& r)
      : time_ns(r.time_ns), range_m(r.range_m), scan_angle_rad(r.scan_angle_rad), flags(r.flags) {}
  ReturnSample sample() const { return {time_ns, range_m, scan_angle_rad, flags}; }
};
static_assert(sizeof(ReturnRecord) == 32 && std::is_trivially_copyable_v<ReturnRecord>);

// An INS solution as 104 bytes: its time and twelve doubles.
struct InsRecord {
  std::int64_t time_ns = 0;
  std::array<double, 12> v{};
  InsRecord() = default;
  explicit InsRecord(const InsSample& s)
      : time_ns(s.time_ns),
        v{s.position.latitude_rad, s.position.longitude_rad, s.position.height_m, s.roll_rad, s.pitch_rad,
          s.heading_rad, s.sigma_attitude_rad[0], s.sigma_attitude_rad[1], s.sigma_attitude_rad[2],
          s.sigma_position_m[0], s.sigma_position_m[1], s.sigma_position_m[2]} {}
  InsSample sample() const {
    InsSample s;
    s.time_ns = time_ns;
    s.position = {v[0], v[1], v[2]};
    s.roll_rad = v[3];
    s.pitch_rad = v[4];
    s.heading_rad = v[5];
    s.sigma_attitude_rad = {v[6], v[7], v[8]};
    s.sigma_position_m = {v[9], v[10], v[11]};
    return s;
  }
};
static_assert(sizeof(InsRecord) == 104 && std::is_trivially_copyable_v<InsRecord>);

}  // namespace

struct ScratchReturnStream::Impl : ScratchCopy<ReturnSample, ReturnRecord, ReturnStream> {
  using ScratchCopy::ScratchCopy;
};
ScratchReturnStream::ScratchReturnStream(ReturnStream& inner, const std::filesystem::path& dir)
    : impl_(std::make_unique<Impl>(inner, dir, "calmon-returns-XXXXXX", "returns")) {}
ScratchReturnStream::~ScratchReturnStream() = default;
const std::string& ScratchReturnStream::problem() const { return impl_->problem(); }
bool ScratchReturnStream::complete() const { return impl_->complete(); }
std::uint64_t ScratchReturnStream::bytes() const { return impl_->bytes(); }
void ScratchReturnStream::rewind() { impl_->rewind(); }
std::size_t ScratchReturnStream::read(std::span<ReturnSample> out) { return impl_->read(out); }

struct ScratchInsStream::Impl : ScratchCopy<InsSample, InsRecord, InsStream> {
  using ScratchCopy::ScratchCopy;
};
ScratchInsStream::ScratchInsStream(InsStream& inner, const std::filesystem::path& dir)
    : impl_(std::make_unique<Impl>(inner, dir, "calmon-ins-XXXXXX", "INS solutions")) {}
ScratchInsStream::~ScratchInsStream() = default;
const std::string& ScratchInsStream::problem() const { return impl_->problem(); }
bool ScratchInsStream::complete() const { return impl_->complete(); }
std::uint64_t ScratchInsStream::bytes() const { return impl_->bytes(); }
void ScratchInsStream::rewind() { impl_->rewind(); }
std::size_t ScratchInsStream::read(std::span<InsSample> out) { return impl_->read(out); }

namespace {
std::ofstream open_out(const std::filesystem::path& f) {
  std::ofstream out(f, std::ios::binary | std::ios::trunc);
  if (!out) throw ReplayError(f.string() + ": cannot create");
  return out;
}
void close_out(std::ofstream& out, const std::filesystem::path& f) {
  out.flush();
  if (!out) throw ReplayError(f.string() + ": write failed");
}
}  // namespace

void write_ins_csv(const std::filesystem::path& file, const std::vector<InsSample>& ins) {
  std::ofstream out = open_out(file);
  out << "time_s,latitude_deg,longitude_deg,height_m,roll_deg,pitch_deg,heading_deg,"
         "sigma_roll_deg,sigma_pitch_deg,sigma_heading_deg,sigma_north_m,sigma_east_m,sigma_down_m\n";
  char buf[512];
  for (const auto& s : ins) {
    std::snprintf(buf, sizeof buf, "%s,%.11f,%.11f,%.4f,%.7f,%.7f,%.7f,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g\n",
                  format_time_s(s.time_ns).c_str(), s.position.latitude_rad / kDeg,
                  s.position.longitude_rad / kDeg, s.position.height_m, s.roll_rad / kDeg,
                  s.pitch_rad / kDeg, s.heading_rad / kDeg, s.sigma_attitude_rad[0] / kDeg,
                  s.sigma_attitude_rad[1] / kDeg, s.sigma_attitude_rad[2] / kDeg,
                  s.sigma_position_m[0], s.sigma_position_m[1], s.sigma_position_m[2]);
    out << buf;
  }
  close_out(out, file);
}

void write_returns_csv(const std::filesystem::path& file, const std::vector<ReturnSample>& returns) {
  std::ofstream out = open_out(file);
  out << "time_s,range_m,scan_azimuth_deg,flags\n";
  char buf[160];
  for (const auto& r : returns) {
    std::snprintf(buf, sizeof buf, "%s,%.4f,%.6f,%u\n", format_time_s(r.time_ns).c_str(), r.range_m,
                  r.scan_angle_rad / kDeg, r.flags);
    out << buf;
  }
  close_out(out, file);
}

void write_pings_csv(const std::filesystem::path& file, const std::vector<ReturnSample>& beams,
                     const std::vector<double>& twtt_s) {
  std::ofstream out = open_out(file);
  const bool times = !twtt_s.empty();
  out << (times ? "time_s,ping,beam_angle_deg,twtt_s,flags\n" : "time_s,ping,beam_angle_deg,range_m,flags\n");
  char buf[192];
  long long ping = -1;
  std::int64_t last = 0;
  for (std::size_t i = 0; i < beams.size(); ++i) {
    const auto& r = beams[i];
    if (ping < 0 || r.time_ns != last) ++ping;
    last = r.time_ns;
    if (times) {
      std::snprintf(buf, sizeof buf, "%s,%lld,%.6f,%.9f,%u\n", format_time_s(r.time_ns).c_str(), ping,
                    r.scan_angle_rad / kDeg, i < twtt_s.size() ? twtt_s[i] : 0.0, r.flags);
    } else {
      std::snprintf(buf, sizeof buf, "%s,%lld,%.6f,%.4f,%u\n", format_time_s(r.time_ns).c_str(), ping,
                    r.scan_angle_rad / kDeg, r.range_m, r.flags);
    }
    out << buf;
  }
  close_out(out, file);
}

void write_svp_csv(const std::filesystem::path& file, const SoundSpeedProfile& svp) {
  std::ofstream out = open_out(file);
  out << "depth_m,sound_speed_mps\n";
  char buf[96];
  for (const auto& s : svp.samples()) {
    std::snprintf(buf, sizeof buf, "%.3f,%.3f\n", s.depth_m, s.speed_mps);
    out << buf;
  }
  close_out(out, file);
}

void write_sbet(const std::filesystem::path& file, const std::vector<InsSample>& ins, std::int64_t offset_ns) {
  std::ofstream out = open_out(file);
  for (const auto& s : ins) {
    std::array<double, kSbetFields> rec{};
    rec[0] = static_cast<double>(s.time_ns - offset_ns) * 1e-9;
    rec[1] = s.position.latitude_rad;
    rec[2] = s.position.longitude_rad;
    rec[3] = s.position.height_m;
    rec[7] = s.roll_rad;
    rec[8] = s.pitch_rad;
    rec[9] = s.heading_rad;  // wander angle zero
    out.write(reinterpret_cast<const char*>(rec.data()), sizeof rec);
  }
  close_out(out, file);
}

void write_truth_csv(const std::filesystem::path& file, const std::vector<TruthRow>& rows) {
  std::ofstream out = open_out(file);
  out << "time_s";
  for (Param p : all_params()) out << ',' << name(p) << '_' << display_unit(p);
  out << '\n';
  char buf[64];
  for (const auto& r : rows) {
    out << format_time_s(r.time_ns);
    for (Param p : all_params()) {
      std::snprintf(buf, sizeof buf, ",%.10g", to_display(p, r.values[index(p)]));
      out << buf;
    }
    out << '\n';
  }
  close_out(out, file);
}

std::vector<TruthRow> read_truth_csv(const std::filesystem::path& file) {
  std::ifstream in(file);
  if (!in) throw ReplayError(file.string() + ": cannot open");
  std::string line;
  std::getline(in, line);
  std::vector<TruthRow> rows;
  unsigned n = 1;
  while (std::getline(in, line)) {
    ++n;
    std::stringstream ss(line);
    std::string cell;
    TruthRow r{};
    std::getline(ss, cell, ',');
    const auto t = parse_time_ns(cell);
    if (!t) fail(file, n, "time_s", "not a time");
    r.time_ns = *t;
    for (Param p : all_params()) {
      if (!std::getline(ss, cell, ',')) fail(file, n, name(p), "missing");
      r.values[index(p)] = from_display(p, number(cell.c_str(), file, n, name(p)));
    }
    rows.push_back(r);
  }
  return rows;
}

}  // namespace calmon
