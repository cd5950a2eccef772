// The hand-over from the DDS listener threads to the daemon's io thread.
//
// Bounded in returns and in bytes (not in items: a thousand small batches and a thousand large
// ones are not the same load). INS solutions are always accepted: they are small, few, and each
// one is needed to georeference the returns around it. When a return batch does not fit, the
// caller is told so and keeps it where it is (the DDS reader, which is KEEP_ALL within resource
// limits, so that the writer is flow-controlled and nothing is lost); the io thread takes the
// backlog once it has drained the queue. Only a batch that could never fit (larger than the
// whole bound) is refused and counted.
//
// Thread-safe; the queue owns its mutex and outlives every thread that pushes into it.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/trajectory.hpp"

#include <cstdint>
#include <deque>
#include <mutex>
#include <vector>

namespace calmon {

class IngestQueue {
 public:
  struct Limits {
    std::size_t max_returns = 4'000'000;       // about 0.4 s at 10 MHz, 400 s at 10 kHz
    std::size_t max_bytes = 256u << 20;        // queued returns and INS solutions
  };
  struct Item {
    bool is_ins = false;
    InsSample ins;
    std::vector<ReturnSample> returns;
  };
  struct Counters {
    std::uint64_t ins = 0, batches = 0, returns = 0;  // accepted
    std::uint64_t refused_returns = 0;                 // in batches larger than the whole bound
    std::uint64_t deferred = 0;                        // pushes told to wait (the backlog stays in DDS)
    std::size_t peak_returns = 0, peak_bytes = 0;
  };

  explicit IngestQueue(Limits limits);
  IngestQueue(const IngestQueue&) = delete;
  IngestQueue& operator=(const IngestQueue&) = delete;

  /// Always accepted. Returns whether the queue was empty (the consumer should be woken).
  bool push_ins(const InsSample& s);
  enum class Push : std::uint8_t { queued_first, queued, full, refused };
  /// A batch: queued (first: the consumer should be woken), full (keep it and offer it later),
  /// or refused (it alone exceeds the bound; counted).
  Push push_returns(std::vector<ReturnSample>&& batch);
  /// Takes everything queued, in arrival order.
  std::deque<Item> take_all();

  std::size_t queued_returns() const;
  std::size_t queued_items() const;
  Counters counters() const;
  const Limits& limits() const { return limits_; }

 private:
  static std::size_t bytes_of(const Item& it);
  const Limits limits_;
  mutable std::mutex mu_;
  std::deque<Item> items_;
  std::size_t returns_ = 0, bytes_ = 0;
  Counters counters_;
};

}  // namespace calmon
