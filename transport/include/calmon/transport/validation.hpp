// The checks the daemon applies to every incoming sensor sample, without DDS: what a sample must
// be to be used, and what a stream's times must be. The subscriber (bus.hpp) applies them on the
// DDS threads; the tests exercise them directly.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/stream.hpp"
#include "calmon/trajectory.hpp"

#include <cstdint>
#include <map>
#include <mutex>
#include <string>
#include <string_view>

namespace calmon::transport {

/// What is wrong with an INS solution as received (status word, then ins_sample_problem), or
/// nullptr.
const char* ins_problem(const InsSample& s, std::uint32_t status);

/// The shape of a return batch as received.
struct BatchShape {
  std::int64_t time_base_ns = 0;
  std::uint32_t offsets = 0, ranges = 0, angles = 0, flags = 0;
};
/// What is wrong with the batch as a whole (too many returns, sequences of different lengths, a
/// time base beyond kMaxAbsTimeNs), or nullptr. Its returns are then checked one by one with
/// return_sample_problem (adjustment.hpp).
const char* batch_problem(const BatchShape& b, std::uint32_t max_returns);

/// One TimeConsensus per sensor id of a stream, thread-safe (two listener threads may run).
class StreamTimes {
 public:
  StreamTimes(std::int64_t max_back_ns, std::int64_t max_jump_ns, int confirm);
  TimeConsensus::Verdict check(const std::string& sensor, std::int64_t time_ns, std::int64_t* jump_ns = nullptr);
  /// Forgets every sensor's consensus (a new sortie).
  void reset();

 private:
  std::int64_t max_back_ns_, max_jump_ns_;
  int confirm_;
  std::mutex mu_;
  std::map<std::string, TimeConsensus> streams_;
};

/// The text of a received string, safe for a terminal and a journal: control characters
/// (escape sequences, carriage returns, bells) and invalid UTF-8 become '?'.
std::string printable(std::string_view text);

}  // namespace calmon::transport
