// A sortie's files as the history reads them (calmon history import, calmond at start): any
// bytes, split at the first NUL into summary.json and health.jsonl, become a record or a
// HistoryError naming the file; a record always goes into the database (an in-memory SQLite)
// and comes back with its ids, counts and estimates as they went in.
#include "calmon/history.hpp"

#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <fstream>
#include <string>

namespace {

namespace fs = std::filesystem;
using namespace calmon;

const fs::path& sortie_dir() {
  static const fs::path d = [] {
    fs::path p = fs::temp_directory_path() / ("calmon-fuzz-history-" + std::to_string(::getpid())) / "lidar0" / "s1";
    fs::create_directories(p);
    return p;
  }();
  return d;
}

bool same(double a, double b) { return (std::isnan(a) && std::isnan(b)) || a == b || (!std::isfinite(a) && std::isnan(b)); }

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static const auto store = history::Store::open(":memory:");
  const std::string in(reinterpret_cast<const char*>(data), size);
  const auto nul = in.find('\0');
  const fs::path& dir = sortie_dir();
  if (nul != std::string::npos) {
    std::ofstream(dir / "summary.json", std::ios::binary | std::ios::trunc) << in.substr(0, nul);
  } else {
    fs::remove(dir / "summary.json");
  }
  std::ofstream(dir / "health.jsonl", std::ios::binary | std::ios::trunc) << (nul == std::string::npos ? in : in.substr(nul + 1));
  history::Sortie s;
  try {
    s = history::sortie_from_dir(dir);
  } catch (const history::HistoryError&) {
    return 0;
  }
  for (const char* t : {"estimate_series", "sortie_alert", "sortie_exclusion", "sortie_parameter", "sortie"}) {
    store->exec(std::string("DELETE FROM ") + t);
  }
  if (store->put(s) != history::PutResult::stored) __builtin_trap();
  const auto back = store->get(s.sensor_id, s.sortie_id);
  if (!back || back->estimates != s.estimates || back->closed != s.closed) __builtin_trap();
  if (back->parameters.size() != s.parameters.size() || back->alerts.size() != s.alerts.size()) __builtin_trap();
  for (std::size_t i = 0; i < s.parameters.size(); ++i) {
    // get() orders parameters by name, as sortie_from_logs reads them (a JSON object's keys).
    if (back->parameters[i].name != s.parameters[i].name) __builtin_trap();
    if (!same(s.parameters[i].final_value, back->parameters[i].final_value)) __builtin_trap();
  }
  return 0;
}
