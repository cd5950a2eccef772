// pings.csv and svp.csv (CONVENTIONS.md; CARIS SVP files: fuzz_caris_svp): any bytes are read or refused with a ReplayError naming
// the line; never a crash. What is read keeps its promises: beams of one ping share its time,
// travel times are positive, a profile's depths increase and its speeds lie in (1000, 2000) m/s.
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  calmon::fuzz::MemFile f(data, size);
  try {
    const calmon::PingsFile p = calmon::read_pings_csv(f.path());
    if (!p.twtt_s.empty() && p.twtt_s.size() != p.beams.size()) __builtin_trap();
    for (double t : p.twtt_s) {
      if (!(t > 0.0)) __builtin_trap();
    }
  } catch (const calmon::ReplayError&) {
  }
  try {
    const calmon::SoundSpeedProfile svp = calmon::read_svp_csv(f.path());
    const auto& s = svp.samples();
    for (std::size_t i = 0; i < s.size(); ++i) {
      if (!(s[i].speed_mps > 1000.0 && s[i].speed_mps < 2000.0)) __builtin_trap();
      if (i > 0 && !(s[i].depth_m > s[i - 1].depth_m)) __builtin_trap();
    }
    // Tracing through whatever was read never crashes.
    (void)svp.trace_for_time(1.0, 0.5, 0.05);
  } catch (const calmon::ReplayError&) {
  }
  return 0;
}
