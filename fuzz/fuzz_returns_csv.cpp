// returns.csv (CONVENTIONS.md): any bytes are read or refused with a ReplayError naming the
// line; every return read passes the daemon's own check.
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  calmon::fuzz::MemFile f(data, size);
  try {
    for (const auto& r : calmon::read_returns_csv(f.path())) {
      if (calmon::return_sample_problem(r, 1e9) != nullptr) __builtin_trap();
    }
  } catch (const calmon::ReplayError&) {
  }
  return 0;
}
