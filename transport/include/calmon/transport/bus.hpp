// calmon's DDS endpoints, behind a plain C++ interface (Cyclone DDS C API inside, RAII).
//
// QoS profiles: INS and returns reliable, keep-all within bounded resource limits (a publisher
// that runs ahead is flow-controlled, nothing is lost silently); estimates and health
// keep-last 1; alerts reliable and transient-local (a console that joins late sees the current
// alerts). Every Cyclone return code is checked; failures throw TransportError with
// dds_strretcode's text. Samples failing validation (validation.hpp: impossible values,
// oversized or inconsistent batches, a time far from the stream's own consensus) are counted
// and dropped. Listener callbacks run on a Cyclone thread: they validate, convert and hand on,
// nothing more. When the consumer cannot take a return batch (its queue is full), the batch is
// held and the rest stays in the reader, so that the writer is flow-controlled; resume() hands
// them on once there is room again.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/trajectory.hpp"
#include "calmon/transport/messages.hpp"

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace calmon::transport {

class TransportError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct TopicNames {
  std::string ins = "calmon/ins";
  std::string returns = "calmon/returns";
  std::string estimate = "calmon/estimate";
  std::string alert = "calmon/alert";
  std::string health = "calmon/health";
  /// <prefix>/ins, <prefix>/returns, <prefix>/estimate, <prefix>/alert, <prefix>/health.
  static TopicNames with_prefix(const std::string& prefix) {
    return {prefix + "/ins", prefix + "/returns", prefix + "/estimate", prefix + "/alert", prefix + "/health"};
  }
};

struct TransportOptions {
  std::uint32_t domain_id = 0;
  TopicNames topics;
  int ins_history_depth = 2000;      // resource limit (samples) of the sensor streams
  int returns_history_depth = 200;
  std::uint32_t max_batch_returns = 100000;
  double max_range_m = 20000.0;
  std::int64_t max_time_backwards_ns = 1'000'000'000;  // older than the stream's consensus by more: dropped
  std::int64_t max_time_jump_ns = 10'000'000'000;      // further ahead: an outlier, unless it is a clock jump
  int time_jump_confirm = 10;                          // consecutive samples that confirm a clock jump
  std::string ins_filter;            // accept INS solutions of this id only ("" = all)
  std::string returns_filter;        // accept return batches of this id only ("" = all)
};

/// Counters of the subscriber side, updated on Cyclone threads.
struct SubscriberCounters {
  std::atomic<std::uint64_t> ins_received{0}, returns_received{0}, batches_received{0};
  std::atomic<std::uint64_t> invalid_ins{0}, invalid_returns{0}, invalid_batches{0};
  std::atomic<std::uint64_t> time_backwards{0}, time_outliers{0}, time_jumps{0}, other_sensor{0};
  // Samples before a stream's first `confirm` agreeing times (the start of every stream).
  std::atomic<std::uint64_t> time_unconfirmed{0};
  // Confirmed jumps back in time (a forward jump is a stream resuming after a silence).
  std::atomic<std::uint64_t> time_jumps_back{0};
  std::atomic<std::uint64_t> refused_returns{0};  // batches the consumer could never take
  std::atomic<std::uint64_t> samples_lost{0}, samples_rejected{0};
  std::atomic<std::uint32_t> ins_publishers{0}, returns_publishers{0};
  std::atomic<std::uint64_t> batch_sequence_gaps{0};
};

/// Participant shared by a process's endpoints. The Cyclone configuration comes from
/// CYCLONEDDS_URI as usual; when it cannot be created the error says what Cyclone reported and
/// which network interfaces exist.
class Participant {
 public:
  explicit Participant(std::uint32_t domain_id);
  ~Participant();
  Participant(const Participant&) = delete;
  Participant& operator=(const Participant&) = delete;
  std::int32_t handle() const { return handle_; }

 private:
  std::int32_t handle_;
};

/// INS solutions and return batches in (the daemon).
class SensorSubscriber {
 public:
  struct Callbacks {
    std::function<void(const std::string& sensor, const InsSample&)> ins;
    /// Takes the batch (moving from it) and returns true, or returns false and leaves it: the
    /// consumer is full and will call resume().
    std::function<bool(const std::string& sensor, std::vector<ReturnSample>& batch)> returns;
  };
  SensorSubscriber(Participant& p, const TransportOptions& o, Callbacks cb);
  ~SensorSubscriber();
  const SubscriberCounters& counters() const;
  /// Reads matched/lost/rejected statuses into the counters (call periodically).
  void poll_status();
  /// Offers the held batch and the reader's backlog again (the consumer has room).
  void resume();
  /// Whether return batches are waiting for room in the consumer.
  bool backlogged() const;
  /// The id of the last sample of another sensor that was ignored ("" when none).
  std::string last_other_sensor() const;
  /// Forgets the streams' time consensus (a new sortie).
  void reset_times();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// INS solutions or return batches out (simulator and replay publishers): one publisher per
/// device, with the writer of its own stream only, so matched-publisher counts mean devices.
enum class Stream : std::uint8_t { ins, returns };
class SensorPublisher {
 public:
  SensorPublisher(Participant& p, const TransportOptions& o, std::string sensor_id, Stream stream);
  ~SensorPublisher();
  void publish(const InsSample& s);
  void publish(std::int64_t time_base_ns, const std::vector<ReturnSample>& batch);
  /// Waits up to timeout for a reader of the stream; returns whether one matched.
  bool wait_for_subscriber(double timeout_s);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Estimates, alerts and health out (the daemon).
class CalibrationPublisher {
 public:
  CalibrationPublisher(Participant& p, const TransportOptions& o);
  ~CalibrationPublisher();
  void publish(const EstimateMessage& m);
  void publish(const AlertMessage& m);
  void publish(const HealthMessage& m);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Estimates, alerts and health in (the console and tests). Each message carries the GUID of
/// the participant that wrote it, so that a client can tell the daemon's from others'.
class CalibrationSubscriber {
 public:
  struct Callbacks {
    std::function<void(EstimateMessage&&)> estimate;
    std::function<void(AlertMessage&&)> alert;
    std::function<void(HealthMessage&&)> health;
  };
  CalibrationSubscriber(Participant& p, const TransportOptions& o, Callbacks cb);
  ~CalibrationSubscriber();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace calmon::transport
