#include "calmon/sortie_log.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <chrono>
#include <cstring>
#include <ctime>
#include <fstream>
#include <stdexcept>

namespace calmon {
namespace fs = std::filesystem;
namespace {

[[noreturn]] void fail(const fs::path& p, const char* what) {
  throw std::runtime_error(p.string() + ": " + what + ": " + std::strerror(errno));
}

// Drops a last line cut short by a crash, so that appends start on a line boundary.
void repair(const fs::path& p) {
  std::error_code ec;
  const auto size = fs::file_size(p, ec);
  if (ec || size == 0) return;
  std::ifstream in(p, std::ios::binary);
  std::string text((std::istreambuf_iterator<char>(in)), {});
  if (text.back() == '\n') return;
  const auto cut = text.rfind('\n');
  fs::resize_file(p, cut == std::string::npos ? 0 : cut + 1);
}

int open_append(const fs::path& p) {
  repair(p);
  const int fd = ::open(p.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) fail(p, "cannot open");
  return fd;
}

std::string utc_now_id() {
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y%m%dT%H%M%SZ", &tm);
  return buf;
}

}  // namespace

SortieLog::SortieLog(const fs::path& log_dir, const std::string& sensor, const std::string& sortie_id, double idle_s) {
  const fs::path base = log_dir / sensor;
  fs::create_directories(base);
  id_ = sortie_id;
  if (id_.empty()) {
    // The newest unfinished sortie, if it was written to within the idle gap.
    std::optional<fs::directory_entry> newest;
    for (const auto& e : fs::directory_iterator(base)) {
      if (!e.is_directory() || fs::exists(e.path() / "summary.json")) continue;
      if (!newest || e.last_write_time() > newest->last_write_time()) newest = e;
    }
    if (newest && fs::exists(newest->path() / "health.jsonl")) {
      const auto age = fs::file_time_type::clock::now() - fs::last_write_time(newest->path() / "health.jsonl");
      if (std::chrono::duration<double>(age).count() < idle_s) id_ = newest->path().filename().string();
    }
    if (id_.empty()) id_ = utc_now_id();
  }
  dir_ = base / id_;
  continued_ = fs::exists(dir_ / "health.jsonl");
  if (fs::exists(dir_ / "summary.json")) fs::remove(dir_ / "summary.json");  // the sortie goes on
  fs::create_directories(dir_);
  health_fd_ = open_append(dir_ / "health.jsonl");
  alerts_fd_ = open_append(dir_ / "alerts.jsonl");
}

SortieLog::~SortieLog() {
  if (health_fd_ >= 0) ::close(health_fd_);
  if (alerts_fd_ >= 0) ::close(alerts_fd_);
}

void SortieLog::append(int fd, const nlohmann::json& j) {
  const std::string line = j.dump() + '\n';
  std::size_t done = 0;
  while (done < line.size()) {
    const ssize_t n = ::write(fd, line.data() + done, line.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      fail(dir_, "write failed");
    }
    done += static_cast<std::size_t>(n);
  }
}

void SortieLog::health(const nlohmann::json& line) { append(health_fd_, line); }
void SortieLog::alert(const nlohmann::json& line) { append(alerts_fd_, line); }

void SortieLog::close(const nlohmann::json& summary) {
  if (closed_) return;
  closed_ = true;
  ::fsync(health_fd_);
  ::fsync(alerts_fd_);
  const fs::path tmp = dir_ / "summary.json.tmp";
  const std::string text = summary.dump(2) + '\n';
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) fail(tmp, "cannot create");
  if (::write(fd, text.data(), text.size()) != static_cast<ssize_t>(text.size())) fail(tmp, "write failed");
  ::fsync(fd);
  ::close(fd);
  fs::rename(tmp, dir_ / "summary.json");
  const int dfd = ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
}

bool judged(ParamState s) { return s == ParamState::nominal || s == ParamState::warning || s == ParamState::drift; }

namespace {
nlohmann::json finite_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }
}  // namespace

nlohmann::json excluded_json(const std::array<std::size_t, kNumBlockStatus>& by_status) {
  nlohmann::json j = nlohmann::json::object();
  for (std::size_t k = 1; k < by_status.size(); ++k) j[std::string(to_string(static_cast<BlockStatus>(k)))] = by_status[k];
  return j;
}

nlohmann::json health_json(const WindowEstimate& e, const DriftDetector& d, const AlignerCounters& c,
                           const HealthContext& ctx) {
  nlohmann::json j;
  j["time_s"] = static_cast<double>(e.time_ns) * 1e-9;
  j["valid"] = e.valid;
  j["calibrated"] = e.calibrated;
  nlohmann::json params = nlohmann::json::object();
  for (Param p : e.estimated) {
    const ParamState st = d.status(p).state;
    params[std::string(name(p))] = {
        {"value", to_display(p, e.estimate[index(p)])},
        {"sigma", finite_or_null(to_display(p, e.sigma[index(p)]))},
        {"reference", to_display(p, d.reference()[index(p)])},
        {"tolerance", to_display(p, d.tolerance()[index(p)])},
        {"statistic", d.status(p).statistic},
        {"state", std::string(to_string(st))},
        {"observable", judged(st)},
        {"determined", e.determined[static_cast<std::size_t>(index(p))]},
        {"unit", std::string(display_unit(p))},
    };
  }
  j["parameters"] = params;
  j["returns_used"] = e.returns_used;
  j["returns_rejected"] = e.returns_rejected;
  j["returns_dropped"] = {{"not_surface", c.dropped_not_surface}, {"invalid", c.dropped_invalid},
                          {"outside_ins", c.dropped_outside_ins}, {"ins_gap", c.dropped_ins_gap},
                          {"late", c.dropped_late},               {"duplicate", c.dropped_duplicate},
                          {"overflow", c.dropped_overflow},       {"decimated", ctx.decimated}};
  j["blocks_used"] = e.blocks_used;
  j["blocks_excluded"] = e.blocks_excluded;
  j["window_excluded_by_reason"] = excluded_json(e.excluded_by_reason);
  std::size_t excluded = 0;
  for (std::size_t k = 1; k < ctx.blocks_by_status.size(); ++k) excluded += ctx.blocks_by_status[k];
  j["sortie_blocks"] = {{"used", ctx.blocks_by_status[0]},
                        {"excluded", excluded},
                        {"excluded_by_reason", excluded_json(ctx.blocks_by_status)}};
  j["roughness_m"] = e.roughness_m;
  j["changes_detected"] = e.changes_detected;
  if (e.change_at_ns) j["window_restarted_at_s"] = static_cast<double>(*e.change_at_ns) * 1e-9;
  if (!ctx.data.reason.empty()) j["data_problem"] = {{"reason", ctx.data.reason}, {"advice", ctx.data.advice}};
  nlohmann::json un = nlohmann::json::array();
  for (const auto& u : e.unobservable) {
    un.push_back({{"parameter", std::string(name(u.param))}, {"reason", u.reason},
                  {"advice", std::string(manoeuvre_advice(u.param))}});
  }
  j["unobservable"] = un;
  j["tpu_horizontal_m"] = e.tpu_horizontal_m;
  j["tpu_vertical_m"] = e.tpu_vertical_m;
  j["sigma0_squared"] = e.sigma0_squared;
  j["joint_chi2"] = d.joint().chi2;
  j["joint_dof"] = d.joint().dof;
  j["joint_threshold"] = d.joint().threshold;
  return j;
}

nlohmann::json alert_json(const Alert& a) {
  const Param p = a.param;
  return {{"time_s", static_cast<double>(a.time_ns) * 1e-9},
          {"parameter", std::string(name(p))},
          {"level", std::string(to_string(a.level))},
          {"previous", std::string(to_string(a.previous))},
          {"estimate", to_display(p, a.estimate)},
          {"sigma", finite_or_null(to_display(p, a.sigma))},
          {"reference", to_display(p, a.reference)},
          {"tolerance", to_display(p, a.tolerance)},
          {"bound", finite_or_null(to_display(p, a.bound))},
          {"statistic", a.statistic},
          {"vertical_effect_m", a.vertical_effect_m},
          {"unit", std::string(display_unit(p))},
          {"message", a.message},
          {"reason", a.reason},
          {"advice", a.advice}};
}

}  // namespace calmon
