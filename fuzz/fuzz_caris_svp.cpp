// CARIS SVP files (read_caris_svp, read_svp's choice between it and svp.csv, and read_svp_casts'
// every cast at its Section time): any bytes are read or refused with a ReplayError naming the
// file; never a crash. What is read keeps the profile's promises (depths increasing, speeds in
// (1000, 2000) m/s) and can be traced; casts are in time order, each a ping's choice.
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

#include <string_view>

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
  // Casts by time, for the CARIS bytes only (read_svp above has put the others through svp.csv's
  // reader, whose 48 MB buffer would be most of each run).
  constexpr std::string_view kCaris = "[SVP_VERSION_";
  if (size < kCaris.size() || std::string_view(reinterpret_cast<const char*>(data), kCaris.size()) != kCaris) return 0;
  for (const auto selection : {calmon::CastSelection::previous_in_time, calmon::CastSelection::nearest_in_time}) {
    try {
      const calmon::SoundSpeedCasts casts = calmon::read_svp_casts(f.path(), selection);
      const auto& c = casts.casts();
      if (c.empty()) __builtin_trap();
      for (std::size_t k = 0; k < c.size(); ++k) {
        if (k > 0 && !(c[k].time_ns > c[k - 1].time_ns)) __builtin_trap();
        if (c[k].profile.samples().empty()) __builtin_trap();
        if (casts.index_at(c[k].time_ns) >= c.size()) __builtin_trap();
      }
      (void)casts.at(c.front().time_ns - 1).trace_for_time(0.5, 0.7, 0.01);
      (void)casts.at(c.back().time_ns + 1).speed_at(3.0);
    } catch (const calmon::ReplayError&) {
    }
  }
  return 0;
}
