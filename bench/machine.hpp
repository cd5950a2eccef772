// What a benchmark ran on, and how much memory it took.
#pragma once

#include <string>

namespace calmon::bench {
std::string machine_description();  // CPU model, cores, memory, compiler, build type
double peak_rss_mib();              // peak resident set size of this process (since the last probe_host())
double peak_rss_mib_of(long pid);    // VmHWM of another process (0: this one); 0 if unknown
double current_rss_mib();

// How this shared host lets the two cores work right now (about a second): a dependent
// floating-point loop and reads through 64 MiB, each on one thread and then on two at once, and
// a chase of random loads through 64 MiB on one.
// A two-thread figure of a benchmark is only as good as these ratios are near 2 (README,
// Figures: what they were on the test machine).
struct HostState {
  double compute_one_s = 0.0;    // the loop alone
  double compute_ratio = 0.0;    // work done per second on two threads / on one
  double read_one_gbps = 0.0;    // reading alone
  double read_ratio = 0.0;       // bytes read per second on two threads / on one
  double latency_ns = 0.0;       // a load through a random cycle over 64 MiB, on one thread
  double checksum = 0.0;         // of the loops' results (kept, so that they are computed)
};
HostState probe_host();
std::string describe(const HostState& h);  // one line, for a benchmark's header and footer
}  // namespace calmon::bench
