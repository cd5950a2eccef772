// ins.csv (CONVENTIONS.md): any bytes are read or refused with a ReplayError naming the line;
// every solution read passes the daemon's own physical check.
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  calmon::fuzz::MemFile f(data, size);
  try {
    calmon::InsDefaults d;
    d.sigma_attitude_rad.setConstant(1e-4);
    d.sigma_position_m.setConstant(0.05);
    for (const auto& s : calmon::read_ins_csv(f.path(), d)) {
      if (calmon::ins_sample_problem(s) != nullptr) __builtin_trap();
    }
  } catch (const calmon::ReplayError&) {
  }
  return 0;
}
