// What a benchmark ran on, and how much memory it took.
#pragma once

#include <map>
#include <string>

namespace calmon::bench {
std::string machine_description();  // CPU model, cores, memory, compiler, build type
double peak_rss_mib();              // peak resident set size of this process (since the last probe_host())
double peak_rss_mib_of(long pid);    // VmHWM of another process (0: this one); 0 if unknown
double current_rss_mib();
// CPU seconds (user + system) so far of each thread of a process (0: this one), summed by thread
// name; empty if unknown. From /proc/<pid>/task/*/stat, to the kernel's clock tick (10 ms).
std::map<std::string, double> thread_cpu_seconds(long pid);
// b - a, name by name (a thread that appeared in between counts from zero).
std::map<std::string, double> cpu_between(const std::map<std::string, double>& a, const std::map<std::string, double>& b);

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
// Probes the host and prints "host <when>: <describe>" and a newline: the line a benchmark prints
// before and after its runs.
void print_host(const char* when);
}  // namespace calmon::bench
