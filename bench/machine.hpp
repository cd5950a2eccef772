// What a benchmark ran on, and how much memory it took.
#pragma once

#include <string>

namespace calmon::bench {
std::string machine_description();  // CPU model, cores, memory, compiler, build type
double peak_rss_mib();              // peak resident set size of this process
double current_rss_mib();
}  // namespace calmon::bench
