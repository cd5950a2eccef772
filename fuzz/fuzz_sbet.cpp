// Applanix SBET: any bytes (a truncated record, NaN, latitudes of 100 rad, times of 1e300) are
// read or refused with a ReplayError naming the record; every solution read passes the daemon's
// physical check.
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  calmon::fuzz::MemFile f(data, size);
  try {
    for (const auto& s : calmon::read_sbet(f.path(), calmon::sbet_offset_ns(1.4e9), {})) {
      if (calmon::ins_sample_problem(s) != nullptr) __builtin_trap();
    }
  } catch (const calmon::ReplayError&) {
  }
  return 0;
}
