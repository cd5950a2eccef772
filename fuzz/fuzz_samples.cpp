// What a hostile DDS peer can send, through what the daemon does with it: each record of the
// input is an INS solution or a return batch with arbitrary field values; the subscriber's checks
// (transport/validation.hpp, the per-stream time consensus) decide what passes, and what passes
// goes into a Monitor as in calmond. No input may crash, hang or trip a sanitizer, and the
// received text filter must leave nothing a terminal would act on.
#include "calmon/monitor.hpp"
#include "calmon/transport/validation.hpp"

#include <cstring>
#include <memory>

namespace {

struct Reader {
  const std::uint8_t* p;
  std::size_t n;
  template <class T>
  T get() {
    T v{};
    const std::size_t k = std::min(sizeof(T), n);
    std::memcpy(&v, p, k);
    p += k;
    n -= k;
    return v;
  }
};

const calmon::MonitorOptions& options() {
  static const calmon::MonitorOptions o = [] {
    calmon::AdjustmentOptions a;
    a.estimate = calmon::mask_of({calmon::Param::boresight_roll, calmon::Param::boresight_pitch,
                                  calmon::Param::boresight_yaw, calmon::Param::range_bias});
    calmon::MonitorOptions m = calmon::monitor_options(a, calmon::by_kind(1.7e-5, 0.01, 0.0005), calmon::default_tolerance());
    m.aligner.return_rate_hz = 10'000;
    return m;
  }();
  return o;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace calmon;
  Reader in{data, size};
  // The sanitiser: whatever comes in, nothing below 0x20 or DEL comes out.
  const std::string text = transport::printable(std::string_view(reinterpret_cast<const char*>(data), std::min<std::size_t>(size, 256)));
  for (unsigned char c : text) {
    if (c < 0x20 || c == 0x7f) __builtin_trap();
  }
  static const auto sensor = std::make_shared<PalmerScanner>(0.349);
  Monitor m(sensor, options());
  transport::StreamTimes ins_times(2'000'000'000, 10'000'000'000, 3), batch_times(2'000'000'000, 10'000'000'000, 3);
  const std::int64_t base = 1'400'000'000'000'000'000;
  for (int record = 0; in.n > 0 && record < 64; ++record) {
    const auto tag = in.get<std::uint8_t>();
    if (tag & 1) {
      InsSample s;
      // Times near the base (the estimator's real path) or anywhere (the validation's).
      s.time_ns = (tag & 2) ? base + in.get<std::int32_t>() * 1000LL : in.get<std::int64_t>();
      s.position.latitude_rad = in.get<double>();
      s.position.longitude_rad = in.get<double>();
      s.position.height_m = in.get<double>();
      s.roll_rad = in.get<double>();
      s.pitch_rad = in.get<double>();
      s.heading_rad = in.get<double>();
      for (int k = 0; k < 3; ++k) s.sigma_attitude_rad[k] = in.get<float>();
      for (int k = 0; k < 3; ++k) s.sigma_position_m[k] = in.get<float>();
      const auto status = in.get<std::uint8_t>() & 1u;
      if (transport::ins_problem(s, status) != nullptr) continue;
      const auto v = ins_times.check("ins", s.time_ns);
      if (v != TimeConsensus::Verdict::accept && v != TimeConsensus::Verdict::jump) continue;
      m.push_ins(s);
    } else {
      transport::BatchShape b;
      b.time_base_ns = (tag & 2) ? base + in.get<std::int32_t>() * 1000LL : in.get<std::int64_t>();
      const std::uint32_t count = in.get<std::uint8_t>();
      b.offsets = b.ranges = b.angles = b.flags = count;
      if ((tag & 4) != 0) b.angles = in.get<std::uint8_t>();
      if (transport::batch_problem(b, 200) != nullptr) continue;
      const auto v = batch_times.check("lidar", b.time_base_ns);
      if (v != TimeConsensus::Verdict::accept && v != TimeConsensus::Verdict::jump) continue;
      for (std::uint32_t k = 0; k < count && in.n > 0; ++k) {
        ReturnSample r;
        r.time_ns = b.time_base_ns + in.get<std::int32_t>();
        r.range_m = in.get<float>();
        r.scan_angle_rad = in.get<float>();
        r.flags = in.get<std::uint8_t>();
        if (return_sample_problem(r, 20'000.0) != nullptr) continue;
        m.push_return(r);
      }
    }
    (void)m.poll();
  }
  (void)m.finish();
  return 0;
}
