#include "machine.hpp"

#include <sys/resource.h>
#include <unistd.h>

#include <fstream>
#include <sstream>
#include <thread>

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

double peak_rss_mib() {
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

}  // namespace calmon::bench
