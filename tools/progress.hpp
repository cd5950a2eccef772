// Progress of a long command on a terminal: one line on stderr, rewritten at most four times a
// second, with the count, the rate and (when the total is known) the share done and the time
// left. Silent when stderr is not a terminal (a log, a pipe, CI).
#pragma once

#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>

namespace calmon::tools {

class Progress {
 public:
  Progress(std::string what, std::string unit, double total = 0.0)
      : what_(std::move(what)), unit_(std::move(unit)), total_(total), on_(isatty(STDERR_FILENO) != 0),
        start_(Clock::now()), last_(start_) {}
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;
  ~Progress() { finish(); }

  void update(double done) {
    done_ = done;
    if (!on_) return;
    const auto now = Clock::now();
    if (now - last_ < std::chrono::milliseconds(250)) return;
    last_ = now;
    draw(false);
  }
  void finish() {
    if (!on_ || finished_) return;
    finished_ = true;
    draw(true);
  }

 private:
  using Clock = std::chrono::steady_clock;
  static std::string amount(double x) {
    char b[32];
    if (x >= 1e9) std::snprintf(b, sizeof b, "%.2f G", x / 1e9);
    else if (x >= 1e6) std::snprintf(b, sizeof b, "%.2f M", x / 1e6);
    else if (x >= 1e4) std::snprintf(b, sizeof b, "%.1f k", x / 1e3);
    else std::snprintf(b, sizeof b, "%.0f ", x);
    return b;
  }
  void draw(bool last) {
    const double s = std::chrono::duration<double>(Clock::now() - start_).count();
    const double rate = s > 0 ? done_ / s : 0.0;
    std::string line = "\r" + what_ + ": " + amount(done_) + unit_ + ", " + amount(rate) + unit_ + "/s";
    char b[64];
    if (total_ > 0) {
      std::snprintf(b, sizeof b, ", %.0f %%", 100.0 * done_ / total_);
      line += b;
      if (!last && rate > 0 && done_ < total_) {
        std::snprintf(b, sizeof b, ", %.0f s left", (total_ - done_) / rate);
        line += b;
      }
    }
    if (last) {
      std::snprintf(b, sizeof b, " in %.1f s", s);
      line += b;
    }
    line += "\033[K";  // clear the rest of the line
    if (last) line += '\n';
    std::fputs(line.c_str(), stderr);
    std::fflush(stderr);
  }
  std::string what_, unit_;
  double total_ = 0.0, done_ = 0.0;
  bool on_ = false, finished_ = false;
  Clock::time_point start_, last_;
};

}  // namespace calmon::tools
