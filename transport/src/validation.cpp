#include "calmon/transport/validation.hpp"

namespace calmon::transport {

const char* ins_problem(const InsSample& s, std::uint32_t status) {
  if (status != 0) return "INS status not nominal";
  return ins_sample_problem(s);
}

const char* batch_problem(const BatchShape& b, std::uint32_t max_returns) {
  if (b.ranges > max_returns) return "more returns than a batch may hold";
  if (b.offsets != b.ranges || b.angles != b.ranges || b.flags != b.ranges) return "sequences of different lengths";
  // Offsets are int32 nanoseconds, so base + offset stays within int64 when the base does.
  if (b.time_base_ns > kMaxAbsTimeNs || b.time_base_ns < -kMaxAbsTimeNs) return "time base beyond +-4e18 ns (126 years from the GPS epoch)";
  return nullptr;
}

StreamTimes::StreamTimes(std::int64_t max_back_ns, std::int64_t max_jump_ns, int confirm)
    : max_back_ns_(max_back_ns), max_jump_ns_(max_jump_ns), confirm_(confirm) {}

TimeConsensus::Verdict StreamTimes::check(const std::string& sensor, std::int64_t t, std::int64_t* jump_ns) {
  std::lock_guard lk(mu_);
  auto it = streams_.try_emplace(sensor, max_back_ns_, max_jump_ns_, confirm_).first;
  const TimeConsensus::Verdict v = it->second.check(t);
  if (jump_ns != nullptr && v == TimeConsensus::Verdict::jump) *jump_ns = it->second.last_jump_ns();
  return v;
}

void StreamTimes::reset() {
  std::lock_guard lk(mu_);
  streams_.clear();
}

std::string printable(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c >= 0x20 && c < 0x7f) {
      out.push_back(static_cast<char>(c));
      ++i;
      continue;
    }
    // A well-formed UTF-8 sequence of 2-4 bytes (no C1 controls) passes; anything else is '?'.
    int len = c >= 0xc2 && c <= 0xdf ? 2 : c >= 0xe0 && c <= 0xef ? 3 : c >= 0xf0 && c <= 0xf4 ? 4 : 0;
    bool ok = len > 0 && i + static_cast<std::size_t>(len) <= s.size();
    for (int k = 1; ok && k < len; ++k) ok = (static_cast<unsigned char>(s[i + static_cast<std::size_t>(k)]) & 0xc0) == 0x80;
    if (ok && len == 2 && c == 0xc2 && static_cast<unsigned char>(s[i + 1]) < 0xa0) ok = false;  // C1 controls
    if (ok) {
      out.append(s.substr(i, static_cast<std::size_t>(len)));
      i += static_cast<std::size_t>(len);
    } else {
      out.push_back('?');
      ++i;
    }
  }
  return out;
}

}  // namespace calmon::transport
