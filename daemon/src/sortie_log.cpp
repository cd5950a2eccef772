#include "calmon/sortie_log.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <fstream>
#include <optional>
#include <stdexcept>

namespace calmon {
namespace fs = std::filesystem;
namespace {

[[noreturn]] void fail(const fs::path& p, const char* what) {
  throw std::runtime_error(p.string() + ": " + what + ": " + std::strerror(errno));
}

// Drops a last line cut short by a crash, so that appends start on a line boundary; returns the
// file's whole lines, parsed (lines that are not JSON are skipped).
std::vector<nlohmann::json> repair_and_read(const fs::path& p) {
  std::vector<nlohmann::json> lines;
  std::error_code ec;
  const auto size = fs::file_size(p, ec);
  if (ec || size == 0) return lines;
  std::ifstream in(p, std::ios::binary);
  std::string text((std::istreambuf_iterator<char>(in)), {});
  if (text.back() != '\n') {
    const auto cut = text.rfind('\n');
    text.resize(cut == std::string::npos ? 0 : cut + 1);
    fs::resize_file(p, text.size());
  }
  std::size_t start = 0;
  while (start < text.size()) {
    const auto end = text.find('\n', start);
    auto j = nlohmann::json::parse(text.begin() + static_cast<std::ptrdiff_t>(start),
                                   text.begin() + static_cast<std::ptrdiff_t>(end), nullptr, false);
    if (!j.is_discarded()) lines.push_back(std::move(j));
    start = end + 1;
  }
  return lines;
}

int open_append(const fs::path& p, std::uint64_t& size) {
  const int fd = ::open(p.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) fail(p, "cannot open");
  struct stat st {};
  size = ::fstat(fd, &st) == 0 ? static_cast<std::uint64_t>(st.st_size) : 0;
  return fd;
}

}  // namespace

std::string utc_sortie_id() {
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y%m%dT%H%M%SZ", &tm);
  return buf;
}

SortieLog::SortieLog(const fs::path& log_dir, const std::string& sensor, const std::string& sortie_id, double idle_s) {
  const fs::path base = log_dir / sensor;
  std::error_code ec;
  fs::create_directories(base, ec);
  if (ec) throw std::runtime_error(base.string() + ": cannot create the log directory: " + ec.message());
  id_ = sortie_id;
  if (id_.empty()) {
    // The newest unfinished sortie, if it was written to within the idle gap.
    std::optional<fs::directory_entry> newest;
    for (const auto& e : fs::directory_iterator(base, ec)) {
      if (!e.is_directory() || fs::exists(e.path() / "summary.json")) continue;
      if (!newest || e.last_write_time() > newest->last_write_time()) newest = e;
    }
    if (newest && fs::exists(newest->path() / "health.jsonl")) {
      const auto age = fs::file_time_type::clock::now() - fs::last_write_time(newest->path() / "health.jsonl");
      if (std::chrono::duration<double>(age).count() < idle_s) id_ = newest->path().filename().string();
    }
    if (id_.empty()) {
      // Named by the UTC time; a second sortie within the same second gets a suffix.
      id_ = utc_sortie_id();
      for (int n = 2; fs::exists(base / id_, ec); ++n) id_ = utc_sortie_id() + "-" + std::to_string(n);
    }
  }
  dir_ = base / id_;
  continued_ = fs::exists(dir_ / "health.jsonl");
  fs::remove(dir_ / "summary.json", ec);  // the sortie goes on
  fs::create_directories(dir_, ec);
  if (ec) throw std::runtime_error(dir_.string() + ": cannot create the sortie directory: " + ec.message());
  const std::vector<nlohmann::json> health = repair_and_read(dir_ / "health.jsonl");
  if (!health.empty()) {
    previous_.first_health = health.front();
    previous_.last_health = health.back();
  }
  previous_.alerts = repair_and_read(dir_ / "alerts.jsonl");
  health_.fd = open_append(dir_ / "health.jsonl", health_.good_size);
  alerts_.fd = open_append(dir_ / "alerts.jsonl", alerts_.good_size);
}

SortieLog::~SortieLog() {
  for (File* f : {&health_, &alerts_}) {
    if (f->fd >= 0) {
      if (f->dirty) (void)::ftruncate(f->fd, static_cast<off_t>(f->good_size));
      ::close(f->fd);
    }
  }
}

bool SortieLog::append(File& f, const nlohmann::json& j) {
  // A partial line left by a failed write goes first; until it is gone nothing is appended.
  if (f.dirty) {
    if (::ftruncate(f.fd, static_cast<off_t>(f.good_size)) != 0) {
      ++lost_;
      last_error_ = std::strerror(errno);
      return false;
    }
    f.dirty = false;
  }
  const std::string line = j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) + '\n';
  std::size_t done = 0;
  while (done < line.size()) {
    const ssize_t n = ::write(f.fd, line.data() + done, line.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      ++lost_;
      last_error_ = n < 0 ? std::strerror(errno) : "nothing written";
      if (done > 0) f.dirty = ::ftruncate(f.fd, static_cast<off_t>(f.good_size)) != 0;
      return false;
    }
    done += static_cast<std::size_t>(n);
  }
  f.good_size += line.size();
  last_error_.clear();
  return true;
}

bool SortieLog::health(const nlohmann::json& line) { return append(health_, line); }
bool SortieLog::alert(const nlohmann::json& line) { return append(alerts_, line); }

bool SortieLog::close(const nlohmann::json& summary) {
  if (closed_) return true;
  ::fsync(health_.fd);
  ::fsync(alerts_.fd);
  const fs::path tmp = dir_ / "summary.json.tmp";
  const std::string text = summary.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) + '\n';
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  bool ok = fd >= 0;
  if (ok) {
    std::size_t done = 0;
    while (ok && done < text.size()) {
      const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
      if (n < 0 && errno == EINTR) continue;
      ok = n > 0;
      if (ok) done += static_cast<std::size_t>(n);
    }
    ok = ok && ::fsync(fd) == 0;
    ok = ::close(fd) == 0 && ok;
  }
  std::error_code ec;
  if (ok) {
    fs::rename(tmp, dir_ / "summary.json", ec);
    ok = !ec;
  }
  if (!ok) {
    last_error_ = ec ? ec.message() : std::strerror(errno);
    fs::remove(tmp, ec);
    return false;
  }
  const int dfd = ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
  closed_ = true;
  return true;
}

}  // namespace calmon
