// CARIS SVP files (read_caris_svp, and read_svp's choice between it and svp.csv): any bytes are
// read or refused with a ReplayError naming the file; never a crash. What is read keeps the
// profile's promises (depths increasing, speeds in (1000, 2000) m/s) and can be traced.
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  calmon::fuzz::MemFile f(data, size);
  for (int k = 0; k < 2; ++k) {
    try {
      const calmon::SoundSpeedProfile svp = k == 0 ? calmon::read_caris_svp(f.path()) : calmon::read_svp(f.path());
      const auto& s = svp.samples();
      if (s.empty()) __builtin_trap();
      for (std::size_t i = 0; i < s.size(); ++i) {
        if (!(s[i].speed_mps > 1000.0 && s[i].speed_mps < 2000.0)) __builtin_trap();
        if (i > 0 && !(s[i].depth_m > s[i - 1].depth_m)) __builtin_trap();
      }
      (void)svp.trace_for_time(0.5, 0.7, 0.01);
      (void)svp.trace_to_depth(0.0, 1.2, s.back().depth_m + 5.0);
    } catch (const calmon::ReplayError&) {
    }
  }
  return 0;
}
