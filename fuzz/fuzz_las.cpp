// LAS and smrmsg: any bytes (a header that lies about its sizes, point counts beyond the file,
// VLRs running into the points, GPS times of 1e300, a week time near int64's end) are read or
// refused with a ReplayError naming the file; every point read has a time within calmon's range.
// The same bytes also go to the smrmsg reader.
#include "calmon/las.hpp"
#include "calmon/replay.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  calmon::fuzz::MemFile f(data, size);
  calmon::LasOptions o;
  o.gps_week = 13999;  // the largest week the command line takes: the sums must not overflow
  try {
    for (const auto& p : calmon::read_las(f.path(), o).points) {
      if (p.time_ns > calmon::kMaxAbsTimeNs || p.time_ns < -calmon::kMaxAbsTimeNs) __builtin_trap();
    }
  } catch (const calmon::ReplayError&) {
  }
  try {
    for (const auto& e : calmon::read_smrmsg(f.path(), calmon::sbet_offset_ns(0.0, 13999))) {
      if (!(e.sigma_attitude_rad.allFinite() && e.sigma_position_m.allFinite())) __builtin_trap();
    }
  } catch (const calmon::ReplayError&) {
  }
  return 0;
}
