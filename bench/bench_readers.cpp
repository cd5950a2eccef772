// The replay readers against the disk: MB/s and rows/s of read_ins_csv, read_returns_csv,
// read_pings_csv and read_sbet on files written by calmon's own writers (a simulated sortie),
// beside the rate at which the same bytes come off the disk (page cache dropped with
// posix_fadvise first) and out of the page cache (a plain read() loop, hot). A reader slower than
// the disk is the bottleneck of `calmon calibrate`; one slower than the cache only when the file
// was just written.
//
// usage: bench_readers [--quick] [--dir DIR] [--runs N]
#include "calmon/replay.hpp"
#include "calmon/simulator.hpp"
#include "machine.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

using namespace calmon;
namespace fs = std::filesystem;

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Drops the file's pages from the page cache (clean pages only: the file is fsync'ed first).
void drop_cache(const fs::path& f) {
  const int fd = ::open(f.c_str(), O_RDONLY);
  if (fd < 0) return;
  ::fdatasync(fd);
  ::posix_fadvise(fd, 0, 0, POSIX_FADV_DONTNEED);
  ::close(fd);
}

// Bytes per second of a plain sequential read() of the whole file in 1 MiB pieces.
double raw_read_rate(const fs::path& f, bool cold) {
  if (cold) drop_cache(f);
  std::vector<char> buf(1 << 20);
  const auto t0 = std::chrono::steady_clock::now();
  const int fd = ::open(f.c_str(), O_RDONLY);
  if (fd < 0) return 0.0;
  std::size_t total = 0;
  for (;;) {
    const ssize_t n = ::read(fd, buf.data(), buf.size());
    if (n <= 0) break;
    total += static_cast<std::size_t>(n);
  }
  ::close(fd);
  return static_cast<double>(total) / seconds_since(t0);
}

struct Figures {
  double best_s = 1e300, median_s = 0.0;
};

Figures time_runs(int runs, const std::function<std::size_t()>& fn, std::size_t& rows) {
  std::vector<double> t;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    rows = fn();
    t.push_back(seconds_since(t0));
  }
  std::sort(t.begin(), t.end());
  return {t.front(), t[t.size() / 2]};
}

void report(const char* label, const fs::path& f, int runs, const std::function<std::size_t()>& fn) {
  const double mb = static_cast<double>(fs::file_size(f)) / 1e6;
  std::size_t rows = 0;
  // The reader with the page cache hot (the file was just written or read), median of runs.
  const Figures hot = time_runs(runs, fn, rows);
  // And once from the disk.
  drop_cache(f);
  std::size_t cold_rows = 0;
  const Figures cold = time_runs(1, fn, cold_rows);
  const double disk = raw_read_rate(f, true) / 1e6;
  const double cache = raw_read_rate(f, false) / 1e6;
  std::printf("| %-12s | %8.1f | %10zu | %9.1f | %9.2f | %9.1f | %9.1f | %9.0f | %7.2f |\n", label, mb, rows,
              mb / hot.median_s, static_cast<double>(rows) / hot.median_s / 1e6, mb / cold.median_s, disk, cache,
              (mb / cold.median_s) / disk);
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  int runs = 3;
  fs::path dir = fs::temp_directory_path() / "calmon-bench-readers";
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") quick = true;
    else if (a == "--dir" && i + 1 < argc) dir = argv[++i];
    else if (a == "--runs" && i + 1 < argc) runs = std::max(1, std::atoi(argv[++i]));
    else {
      std::fprintf(stderr, "usage: bench_readers [--quick] [--dir DIR] [--runs N]\n");
      return 2;
    }
  }
  fs::create_directories(dir);
  std::printf("calmon replay-reader benchmark\nmachine: %s\nfiles in %s\n\n", bench::machine_description().c_str(),
              dir.c_str());
  bench::print_host("before");
  std::printf("\n");

  // A production sortie from the simulator, written by calmon's writers: lidar returns at the
  // scenario's rate, the INS at 200 Hz, and the same INS as an SBET; a multibeam transect run.
  sim::Scenario sc;
  sc.pulse_rate_hz = 10'000.0;
  sc.lines = {sim::production_line(0.0, quick ? 30.0 : 120.0, 0.3)};
  const sim::SimulatedSortie s = sim::simulate(sc);
  const sim::Scenario mb = sim::multibeam_transects();
  const sim::SimulatedSortie ms = sim::simulate(mb);
  const fs::path ins = dir / "ins.csv", returns = dir / "returns.csv", pings = dir / "pings.csv",
                 sbet = dir / "sbet.out";
  write_ins_csv(ins, s.ins);
  write_returns_csv(returns, s.returns);
  write_pings_csv(pings, ms.returns);
  write_sbet(sbet, s.ins, 0);

  std::printf("Reader rates: hot = page cache warm (median of %d runs), cold = page cache dropped first (one run);\n"
              "disk and cache = a plain read() of the same bytes, cold and hot; last column: cold reader / disk.\n\n",
              runs);
  std::printf("| %-12s | %8s | %10s | %9s | %9s | %9s | %9s | %9s | %7s |\n", "file", "MB", "rows", "hot MB/s",
              "hot Mrow/s", "cold MB/s", "disk MB/s", "cache MB/s", "cold/disk");
  std::printf("|--------------|----------|------------|-----------|-----------|-----------|-----------|-----------|---------|\n");
  const InsDefaults defaults{};
  report("ins.csv", ins, runs, [&] { return read_ins_csv(ins, defaults).size(); });
  report("returns.csv", returns, runs, [&] { return read_returns_csv(returns).size(); });
  report("pings.csv", pings, runs, [&] { return read_pings_csv(pings).beams.size(); });
  report("SBET", sbet, runs, [&] { return read_sbet(sbet, 0, defaults).size(); });
  std::printf("\npeak RSS %.0f MiB\n", bench::peak_rss_mib());
  bench::print_host("after");
  std::error_code ec;
  fs::remove_all(dir, ec);
  return 0;
}
