#include "machine.hpp"

#include <sys/resource.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>
#include <utility>
#include <vector>

namespace calmon::bench {

std::string machine_description() {
  std::string cpu = "unknown CPU";
  std::ifstream info("/proc/cpuinfo");
  for (std::string line; std::getline(info, line);) {
    if (line.rfind("model name", 0) == 0) {
      cpu = line.substr(line.find(':') + 2);
      break;
    }
  }
  const long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGE_SIZE);
  std::ostringstream os;
  os << cpu << ", " << std::thread::hardware_concurrency() << " cores, "
     << (static_cast<double>(pages) * static_cast<double>(page) / (1024.0 * 1024.0 * 1024.0)) << " GiB; g++ "
     << __VERSION__;
#ifdef NDEBUG
  os << ", optimised build";
#else
  os << ", DEBUG build (figures not representative)";
#endif
  return os.str();
}

double peak_rss_mib_of(long pid) {
  std::ifstream s(pid > 0 ? "/proc/" + std::to_string(pid) + "/status" : std::string("/proc/self/status"));
  for (std::string line; std::getline(s, line);) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return 0.0;
}

double peak_rss_mib() {
  // VmHWM, the process's peak resident set, which probe_host() resets after its own buffers
  // (getrusage's maximum keeps the peak of every thread that has exited, the probe's too).
  if (const double hwm = peak_rss_mib_of(0); hwm > 0) return hwm;
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_maxrss) / 1024.0;
}

double current_rss_mib() {
  std::ifstream s("/proc/self/statm");
  long size = 0, resident = 0;
  s >> size >> resident;
  return static_cast<double>(resident) * static_cast<double>(sysconf(_SC_PAGE_SIZE)) / (1024.0 * 1024.0);
}

std::map<std::string, double> thread_cpu_seconds(long pid) {
  std::map<std::string, double> out;
  const std::string base = pid > 0 ? "/proc/" + std::to_string(pid) + "/task" : std::string("/proc/self/task");
  const double tick = static_cast<double>(sysconf(_SC_CLK_TCK));
  std::error_code ec;
  for (const auto& task : std::filesystem::directory_iterator(base, ec)) {
    std::string comm, stat;
    std::getline(std::ifstream(task.path() / "comm"), comm);
    std::getline(std::ifstream(task.path() / "stat"), stat);
    // After the command's closing parenthesis: state (field 3) ... utime (14), stime (15).
    const std::size_t close = stat.rfind(')');
    if (close == std::string::npos) continue;
    std::istringstream rest(stat.substr(close + 1));
    std::string field;
    double utime = 0, stime = 0;
    for (int k = 3; k <= 15 && rest >> field; ++k) {
      if (k == 14) utime = std::stod(field);
      if (k == 15) stime = std::stod(field);
    }
    out[comm] += (utime + stime) / tick;
  }
  return out;
}

std::map<std::string, double> cpu_between(const std::map<std::string, double>& a, const std::map<std::string, double>& b) {
  std::map<std::string, double> d;
  for (const auto& [name, t] : b) {
    const auto it = a.find(name);
    d[name] = t - (it == a.end() ? 0.0 : it->second);
  }
  return d;
}

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// A chain of dependent multiply-adds: the core's latency, nothing from memory.
double compute_loop() {
  volatile double seed = 1.0;
  double x = seed;
  for (int i = 0; i < 60'000'000; ++i) x = x * 0.9999999 + 1e-7;
  return x;
}

// Sums a buffer in four independent chains: bound by the memory read rate, not the adds.
double read_through(const std::vector<double>& v) {
  double a = 0.0, b = 0.0, c = 0.0, d = 0.0;
  for (std::size_t i = 0; i + 3 < v.size(); i += 4) {
    a += v[i];
    b += v[i + 1];
    c += v[i + 2];
    d += v[i + 3];
  }
  return a + b + c + d;
}

// Nanoseconds a load through a random cycle over 64 MiB: memory's latency, TLB misses included.
double chase_latency_ns() {
  const std::size_t n = (64u << 20) / sizeof(std::uint32_t);
  std::vector<std::uint32_t> order(n), next(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = static_cast<std::uint32_t>(i);
  std::uint64_t s = 88172645463325252ull;  // xorshift64, a fixed seed: the same cycle every run
  for (std::size_t i = n - 1; i > 0; --i) {
    s ^= s << 13;
    s ^= s >> 7;
    s ^= s << 17;
    std::swap(order[i], order[s % (i + 1)]);
  }
  for (std::size_t i = 0; i < n; ++i) next[order[i]] = order[(i + 1) % n];
  constexpr int kSteps = 2'000'000;
  std::uint32_t p = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < kSteps; ++i) p = next[p];
  const double ns = seconds_since(t0) / kSteps * 1e9;
  return p == n ? -1.0 : ns;  // p used: the chase is not removed (p < n always)
}

// Runs f0 on one thread, then f0 and f1 on two at once; the seconds of each.
template <class F0, class F1>
std::pair<double, double> one_then_two(F0&& f0, F1&& f1) {
  auto t0 = std::chrono::steady_clock::now();
  f0();
  const double one = seconds_since(t0);
  t0 = std::chrono::steady_clock::now();
  std::thread other(f1);
  f0();
  other.join();
  return {one, seconds_since(t0)};
}

}  // namespace

HostState probe_host() {
  HostState h;
  double x0 = 0.0, x1 = 0.0;  // each thread's own results
  const auto [c1, c2] = one_then_two([&] { x0 += compute_loop(); }, [&] { x1 += compute_loop(); });
  h.compute_one_s = c1;
  h.compute_ratio = 2.0 * c1 / c2;
  // Two 64 MiB buffers (twice the L3 cache of the test machine), their pages made before they
  // are timed, each read three times.
  constexpr std::size_t kDoubles = (64u << 20) / sizeof(double);
  constexpr int kReads = 3;
  const std::vector<double> a(kDoubles, 1.0), b(kDoubles, 2.0);
  auto reads = [](const std::vector<double>& v) {
    double s = 0.0;
    for (int k = 0; k < kReads; ++k) s += read_through(v);
    return s;
  };
  const auto [r1, r2] = one_then_two([&] { x0 += reads(a); }, [&] { x1 += reads(b); });
  const double bytes = kReads * static_cast<double>(kDoubles * sizeof(double));
  h.read_one_gbps = bytes / r1 / 1e9;
  h.read_ratio = 2.0 * r1 / r2;
  h.checksum = x0 + x1;
  h.latency_ns = chase_latency_ns();
  // The probe's 128 MiB of buffers are freed: the peak resident set starts again from here, so
  // that a benchmark's peak RSS is its own (Linux: "5" in clear_refs resets VmHWM).
  std::ofstream("/proc/self/clear_refs") << "5";
  return h;
}

std::string describe(const HostState& h) {
  char line[200];
  std::snprintf(line, sizeof line,
                "a compute loop %.2f s alone, x%.2f on two threads; reading memory %.1f GB/s alone, x%.2f on "
                "two; a random load %.0f ns",
                h.compute_one_s, h.compute_ratio, h.read_one_gbps, h.read_ratio, h.latency_ns);
  return line;
}

void print_host(const char* when) { std::printf("host %s: %s\n", when, describe(probe_host()).c_str()); }

}  // namespace calmon::bench
