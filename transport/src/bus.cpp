#include "calmon/transport/bus.hpp"

#include <dds/dds.h>

#include "calmon.h"

#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <mutex>
#include <numbers>
#include <thread>
#include <utility>

namespace calmon::transport {
namespace {

void check(dds_return_t rc, const char* what) {
  if (rc < 0) throw TransportError(std::string(what) + ": " + dds_strretcode(rc));
}

dds_entity_t checked(dds_entity_t e, const char* what) {
  if (e < 0) throw TransportError(std::string(what) + ": " + dds_strretcode(e));
  return e;
}

struct QosDeleter {
  void operator()(dds_qos_t* q) const { dds_delete_qos(q); }
};
using Qos = std::unique_ptr<dds_qos_t, QosDeleter>;

// Sensor streams: reliable, KEEP_ALL within bounded resources, so that a publisher that runs
// ahead is flow-controlled (blocks up to 10 s) rather than silently losing samples.
Qos stream_qos(int depth) {
  Qos q(dds_create_qos());
  dds_qset_reliability(q.get(), DDS_RELIABILITY_RELIABLE, DDS_SECS(10));
  dds_qset_history(q.get(), DDS_HISTORY_KEEP_ALL, 0);
  dds_qset_resource_limits(q.get(), depth, DDS_LENGTH_UNLIMITED, DDS_LENGTH_UNLIMITED);
  return q;
}

Qos make_qos(bool reliable, int depth, bool transient_local) {
  Qos q(dds_create_qos());
  if (reliable) {
    dds_qset_reliability(q.get(), DDS_RELIABILITY_RELIABLE, DDS_SECS(1));
  } else {
    dds_qset_reliability(q.get(), DDS_RELIABILITY_BEST_EFFORT, 0);
  }
  dds_qset_history(q.get(), DDS_HISTORY_KEEP_LAST, depth);
  if (transient_local) dds_qset_durability(q.get(), DDS_DURABILITY_TRANSIENT_LOCAL);
  return q;
}

// A Cyclone entity deleted on destruction (children first, as Cyclone does).
class Entity {
 public:
  Entity() = default;
  explicit Entity(dds_entity_t h) : h_(h) {}
  Entity(Entity&& o) noexcept : h_(std::exchange(o.h_, 0)) {}
  Entity& operator=(Entity&& o) noexcept {
    reset();
    h_ = std::exchange(o.h_, 0);
    return *this;
  }
  ~Entity() { reset(); }
  void reset() {
    if (h_ > 0) dds_delete(h_);
    h_ = 0;
  }
  dds_entity_t get() const { return h_; }

 private:
  dds_entity_t h_ = 0;
};

Entity make_topic(dds_entity_t pp, const dds_topic_descriptor_t* desc, const std::string& name) {
  return Entity(checked(dds_create_topic(pp, desc, name.c_str(), nullptr, nullptr), ("create topic " + name).c_str()));
}

Entity make_writer(dds_entity_t pp, dds_entity_t topic, const Qos& q, const char* what) {
  return Entity(checked(dds_create_writer(pp, topic, q.get(), nullptr), what));
}

template <class Arg>
Entity make_reader(dds_entity_t pp, dds_entity_t topic, const Qos& q, void (*cb)(dds_entity_t, void*), Arg* arg,
                   const char* what) {
  dds_listener_t* l = dds_create_listener(arg);
  dds_lset_data_available(l, cb);
  const dds_entity_t r = dds_create_reader(pp, topic, q.get(), l);
  dds_delete_listener(l);
  return Entity(checked(r, what));
}

// Takes every available sample on loan and hands the valid ones to f.
template <class T, class F>
void take_all(dds_entity_t reader, F&& f) {
  constexpr int kMax = 64;
  for (;;) {
    void* samples[kMax] = {nullptr};
    dds_sample_info_t infos[kMax];
    const dds_return_t n = dds_take(reader, samples, infos, kMax, kMax);
    if (n <= 0) return;  // n < 0: an error of the reader; nothing to hand on
    for (int i = 0; i < n; ++i) {
      if (infos[i].valid_data) f(*static_cast<const T*>(samples[i]));
    }
    dds_return_loan(reader, samples, n);
    if (n < kMax) return;
  }
}

std::string bounded(const char* s, std::size_t cap) { return std::string(s, strnlen(s, cap)); }

template <std::size_t N>
void copy_to(char (&dst)[N], const std::string& s) {
  const std::size_t n = std::min(s.size(), N - 1);
  std::memcpy(dst, s.data(), n);
  dst[n] = '\0';
}

bool finite_all(std::initializer_list<double> v) {
  for (double x : v) {
    if (!std::isfinite(x)) return false;
  }
  return true;
}

calmon_ParameterState to_idl(ParamState s) {
  switch (s) {
    case ParamState::unobservable:
      return calmon_STATE_UNOBSERVABLE;
    case ParamState::nominal:
      return calmon_STATE_NOMINAL;
    case ParamState::warning:
      return calmon_STATE_WARNING;
    case ParamState::drift:
      return calmon_STATE_DRIFT;
    case ParamState::blind:
      return calmon_STATE_BLIND;
  }
  return calmon_STATE_UNOBSERVABLE;
}

ParamState from_idl(calmon_ParameterState s) {
  switch (s) {
    case calmon_STATE_NOMINAL:
      return ParamState::nominal;
    case calmon_STATE_WARNING:
      return ParamState::warning;
    case calmon_STATE_DRIFT:
      return ParamState::drift;
    case calmon_STATE_BLIND:
      return ParamState::blind;
    default:
      return ParamState::unobservable;
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------

Participant::Participant(std::uint32_t domain_id)
    : handle_(checked(dds_create_participant(domain_id, nullptr, nullptr), "create participant")) {}

Participant::~Participant() { dds_delete(handle_); }

// ---------------------------------------------------------------------------------------------

struct SensorSubscriber::Impl {
  TransportOptions opt;
  Callbacks cb;
  SubscriberCounters counters;
  std::mutex mu;  // guards the per-sensor bookkeeping below (two listener threads may run)
  std::map<std::string, std::int64_t> newest_ins, newest_batch;
  std::map<std::string, std::uint32_t> last_seq;
  Entity ins_topic, ret_topic, ins_reader, ret_reader;

  bool accept_sensor(const std::string& filter, const std::string& s) {
    if (!filter.empty() && s != filter) {
      ++counters.other_sensor;
      return false;
    }
    return true;
  }
  bool in_order(std::map<std::string, std::int64_t>& newest, const std::string& s, std::int64_t t) {
    std::lock_guard lk(mu);
    auto [it, fresh] = newest.try_emplace(s, t);
    if (!fresh && t < it->second - opt.max_time_backwards_ns) {
      ++counters.time_backwards;
      return false;
    }
    it->second = std::max(it->second, t);
    return true;
  }

  static void on_ins(dds_entity_t reader, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_all<calmon_InsSolution>(reader, [self](const calmon_InsSolution& m) { self->handle(m); });
  }
  static void on_returns(dds_entity_t reader, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_all<calmon_ReturnBatch>(reader, [self](const calmon_ReturnBatch& m) { self->handle(m); });
  }

  void handle(const calmon_InsSolution& m) {
    ++counters.ins_received;
    const std::string sensor = bounded(m.sensor_id, sizeof m.sensor_id);
    if (!accept_sensor(opt.ins_filter, sensor)) return;
    const bool ok = m.status == 0 &&
                    finite_all({m.latitude_rad, m.longitude_rad, m.height_m, m.roll_rad, m.pitch_rad, m.heading_rad,
                                m.sigma_roll_rad, m.sigma_pitch_rad, m.sigma_heading_rad, m.sigma_north_m,
                                m.sigma_east_m, m.sigma_down_m}) &&
                    std::abs(m.latitude_rad) <= std::numbers::pi / 2 && std::abs(m.longitude_rad) <= 2 * std::numbers::pi &&
                    std::abs(m.roll_rad) <= std::numbers::pi && std::abs(m.pitch_rad) <= std::numbers::pi / 2 &&
                    std::abs(m.heading_rad) <= 4 * std::numbers::pi && m.height_m > -1e4 && m.height_m < 1e5 &&
                    m.sigma_roll_rad >= 0 && m.sigma_pitch_rad >= 0 && m.sigma_heading_rad >= 0 &&
                    m.sigma_north_m >= 0 && m.sigma_east_m >= 0 && m.sigma_down_m >= 0;
    if (!ok) {
      ++counters.invalid_ins;
      return;
    }
    if (!in_order(newest_ins, sensor, m.time_ns)) return;
    InsSample s;
    s.time_ns = m.time_ns;
    s.position = {m.latitude_rad, m.longitude_rad, m.height_m};
    s.roll_rad = m.roll_rad;
    s.pitch_rad = m.pitch_rad;
    s.heading_rad = m.heading_rad;
    s.sigma_attitude_rad = {m.sigma_roll_rad, m.sigma_pitch_rad, m.sigma_heading_rad};
    s.sigma_position_m = {m.sigma_north_m, m.sigma_east_m, m.sigma_down_m};
    if (cb.ins) cb.ins(sensor, s);
  }

  void handle(const calmon_ReturnBatch& m) {
    ++counters.batches_received;
    const std::string sensor = bounded(m.sensor_id, sizeof m.sensor_id);
    if (!accept_sensor(opt.returns_filter, sensor)) return;
    const std::uint32_t n = m.range_m._length;
    if (n > opt.max_batch_returns || m.time_offset_ns._length != n || m.scan_angle_rad._length != n ||
        m.flags._length != n) {
      ++counters.invalid_batches;
      return;
    }
    counters.returns_received += n;
    if (!in_order(newest_batch, sensor, m.time_base_ns)) return;
    {
      std::lock_guard lk(mu);
      auto [it, fresh] = last_seq.try_emplace(sensor, m.sequence_number);
      if (!fresh && m.sequence_number > it->second + 1) counters.batch_sequence_gaps += m.sequence_number - it->second - 1;
      if (!fresh) it->second = std::max(it->second, m.sequence_number);
    }
    std::vector<ReturnSample> out;
    out.reserve(n);
    for (std::uint32_t i = 0; i < n; ++i) {
      const double r = m.range_m._buffer[i], a = m.scan_angle_rad._buffer[i];
      if (!std::isfinite(r) || !std::isfinite(a) || r <= 0.0 || r > opt.max_range_m ||
          std::abs(a) > 4 * std::numbers::pi) {
        ++counters.invalid_returns;
        continue;
      }
      out.push_back({m.time_base_ns + m.time_offset_ns._buffer[i], r, a, m.flags._buffer[i]});
    }
    if (cb.returns && !out.empty()) cb.returns(sensor, std::move(out));
  }
};

SensorSubscriber::SensorSubscriber(Participant& p, const TransportOptions& o, Callbacks cb) : impl_(std::make_unique<Impl>()) {
  impl_->opt = o;
  impl_->cb = std::move(cb);
  const dds_entity_t pp = p.handle();
  impl_->ins_topic = make_topic(pp, &calmon_InsSolution_desc, o.topics.ins);
  impl_->ret_topic = make_topic(pp, &calmon_ReturnBatch_desc, o.topics.returns);
  impl_->ins_reader = make_reader(pp, impl_->ins_topic.get(), stream_qos(o.ins_history_depth), &Impl::on_ins,
                                  impl_.get(), "create INS reader");
  impl_->ret_reader = make_reader(pp, impl_->ret_topic.get(), stream_qos(o.returns_history_depth),
                                  &Impl::on_returns, impl_.get(), "create returns reader");
}

SensorSubscriber::~SensorSubscriber() {
  // Readers first: Cyclone waits for their listener callbacks to finish.
  impl_->ins_reader.reset();
  impl_->ret_reader.reset();
}

const SubscriberCounters& SensorSubscriber::counters() const { return impl_->counters; }

void SensorSubscriber::poll_status() {
  for (auto [reader, pubs] : {std::pair{impl_->ins_reader.get(), &impl_->counters.ins_publishers},
                              std::pair{impl_->ret_reader.get(), &impl_->counters.returns_publishers}}) {
    dds_subscription_matched_status_t m{};
    check(dds_get_subscription_matched_status(reader, &m), "subscription matched status");
    *pubs = static_cast<std::uint32_t>(m.current_count);
    dds_sample_lost_status_t lost{};
    check(dds_get_sample_lost_status(reader, &lost), "sample lost status");
    impl_->counters.samples_lost += static_cast<std::uint64_t>(lost.total_count_change);
    dds_sample_rejected_status_t rej{};
    check(dds_get_sample_rejected_status(reader, &rej), "sample rejected status");
    impl_->counters.samples_rejected += static_cast<std::uint64_t>(rej.total_count_change);
  }
}

// ---------------------------------------------------------------------------------------------

struct SensorPublisher::Impl {
  std::string sensor;
  Entity ins_topic, ret_topic, ins_writer, ret_writer;
  std::uint32_t seq = 0;
  std::vector<std::int32_t> offsets;
  std::vector<double> ranges, angles;
  std::vector<std::uint32_t> flags;
};

SensorPublisher::SensorPublisher(Participant& p, const TransportOptions& o, std::string sensor_id, Stream stream)
    : impl_(std::make_unique<Impl>()) {
  impl_->sensor = std::move(sensor_id);
  const dds_entity_t pp = p.handle();
  if (stream == Stream::ins) {
    impl_->ins_topic = make_topic(pp, &calmon_InsSolution_desc, o.topics.ins);
    impl_->ins_writer = make_writer(pp, impl_->ins_topic.get(), stream_qos(o.ins_history_depth), "create INS writer");
  } else {
    impl_->ret_topic = make_topic(pp, &calmon_ReturnBatch_desc, o.topics.returns);
    impl_->ret_writer =
        make_writer(pp, impl_->ret_topic.get(), stream_qos(o.returns_history_depth), "create returns writer");
  }
}

SensorPublisher::~SensorPublisher() = default;

void SensorPublisher::publish(const InsSample& s) {
  if (impl_->ins_writer.get() <= 0) throw TransportError("publish INS: this publisher has no INS stream");
  calmon_InsSolution m{};
  copy_to(m.sensor_id, impl_->sensor);
  m.time_ns = s.time_ns;
  m.latitude_rad = s.position.latitude_rad;
  m.longitude_rad = s.position.longitude_rad;
  m.height_m = s.position.height_m;
  m.roll_rad = s.roll_rad;
  m.pitch_rad = s.pitch_rad;
  m.heading_rad = s.heading_rad;
  m.sigma_roll_rad = s.sigma_attitude_rad[0];
  m.sigma_pitch_rad = s.sigma_attitude_rad[1];
  m.sigma_heading_rad = s.sigma_attitude_rad[2];
  m.sigma_north_m = s.sigma_position_m[0];
  m.sigma_east_m = s.sigma_position_m[1];
  m.sigma_down_m = s.sigma_position_m[2];
  check(dds_write(impl_->ins_writer.get(), &m), "write INS");
}

void SensorPublisher::publish(std::int64_t base, const std::vector<ReturnSample>& batch) {
  Impl& d = *impl_;
  if (d.ret_writer.get() <= 0) throw TransportError("publish returns: this publisher has no returns stream");
  const auto n = batch.size();
  d.offsets.resize(n);
  d.ranges.resize(n);
  d.angles.resize(n);
  d.flags.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    d.offsets[i] = static_cast<std::int32_t>(batch[i].time_ns - base);
    d.ranges[i] = batch[i].range_m;
    d.angles[i] = batch[i].scan_angle_rad;
    d.flags[i] = batch[i].flags;
  }
  calmon_ReturnBatch m{};
  copy_to(m.sensor_id, d.sensor);
  m.time_base_ns = base;
  m.sequence_number = ++d.seq;
  const auto len = static_cast<std::uint32_t>(n);
  // dds_write serialises synchronously and never takes ownership of these buffers.
  m.time_offset_ns = {len, len, d.offsets.data(), false};
  m.range_m = {len, len, d.ranges.data(), false};
  m.scan_angle_rad = {len, len, d.angles.data(), false};
  m.flags = {len, len, d.flags.data(), false};
  check(dds_write(d.ret_writer.get(), &m), "write returns");
}

bool SensorPublisher::wait_for_subscriber(double timeout_s) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  const dds_entity_t w = impl_->ins_writer.get() > 0 ? impl_->ins_writer.get() : impl_->ret_writer.get();
  while (std::chrono::steady_clock::now() < end) {
    dds_publication_matched_status_t a{};
    check(dds_get_publication_matched_status(w, &a), "publication matched status");
    if (a.current_count > 0) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return false;
}

// ---------------------------------------------------------------------------------------------

struct CalibrationPublisher::Impl {
  Entity est_topic, alert_topic, health_topic, est_writer, alert_writer, health_writer;
};

CalibrationPublisher::CalibrationPublisher(Participant& p, const TransportOptions& o) : impl_(std::make_unique<Impl>()) {
  const dds_entity_t pp = p.handle();
  impl_->est_topic = make_topic(pp, &calmon_CalibrationEstimate_desc, o.topics.estimate);
  impl_->alert_topic = make_topic(pp, &calmon_DriftAlert_desc, o.topics.alert);
  impl_->health_topic = make_topic(pp, &calmon_DaemonHealth_desc, o.topics.health);
  impl_->est_writer = make_writer(pp, impl_->est_topic.get(), make_qos(true, 1, false), "create estimate writer");
  // Alerts: the latest per (sensor, parameter) instance survives for late joiners.
  impl_->alert_writer = make_writer(pp, impl_->alert_topic.get(), make_qos(true, 1, true), "create alert writer");
  impl_->health_writer = make_writer(pp, impl_->health_topic.get(), make_qos(true, 1, false), "create health writer");
}

CalibrationPublisher::~CalibrationPublisher() = default;

void CalibrationPublisher::publish(const EstimateMessage& e) {
  calmon_CalibrationEstimate m{};
  copy_to(m.sensor_id, e.sensor_id);
  m.time_ns = e.time_ns;
  m.window_s = e.window_s;
  m.blocks_used = e.blocks_used;
  m.blocks_excluded = e.blocks_excluded;
  m.returns_used = e.returns_used;
  m.returns_rejected = e.returns_rejected;
  m.sigma0_squared = e.sigma0_squared;
  m.tpu_horizontal_m = e.tpu_horizontal_m;
  m.tpu_vertical_m = e.tpu_vertical_m;
  m.joint_chi2 = e.joint_chi2;
  m.joint_dof = e.joint_dof;
  m.joint_threshold = e.joint_threshold;
  for (int i = 0; i < kNumParams; ++i) {
    const ParameterMessage& p = e.parameters[static_cast<std::size_t>(i)];
    calmon_ParameterEstimate& q = m.parameters[i];
    copy_to(q.name, std::string(name(param_at(i))));
    q.estimated = p.estimated;
    q.observable = p.observable;
    q.value = p.value;
    q.sigma = p.sigma;
    q.reference = p.reference;
    q.reference_sigma = p.reference_sigma;
    q.tolerance = p.tolerance;
    q.statistic = p.statistic;
    q.state = to_idl(p.state);
  }
  copy_to(m.advice, e.advice);
  m.valid = e.valid;
  m.calibrated = e.calibrated;
  m.roughness_m = e.roughness_m;
  for (std::size_t k = 0; k < e.blocks_excluded_by_reason.size(); ++k) m.blocks_excluded_by_reason[k] = e.blocks_excluded_by_reason[k];
  m.changes_detected = e.changes_detected;
  copy_to(m.data_problem, e.data_problem);
  copy_to(m.data_advice, e.data_advice);
  check(dds_write(impl_->est_writer.get(), &m), "write estimate");
}

void CalibrationPublisher::publish(const AlertMessage& a) {
  calmon_DriftAlert m{};
  copy_to(m.sensor_id, a.sensor_id);
  copy_to(m.parameter, std::string(name(a.alert.param)));
  m.time_ns = a.alert.time_ns;
  m.level = to_idl(a.alert.level);
  m.previous = to_idl(a.alert.previous);
  m.estimate = a.alert.estimate;
  m.sigma = a.alert.sigma;
  m.reference = a.alert.reference;
  m.reference_sigma = a.alert.reference_sigma;
  m.tolerance = a.alert.tolerance;
  m.bound = a.alert.bound;
  m.statistic = a.alert.statistic;
  m.vertical_effect_m = a.alert.vertical_effect_m;
  copy_to(m.message, a.alert.message);
  check(dds_write(impl_->alert_writer.get(), &m), "write alert");
}

void CalibrationPublisher::publish(const HealthMessage& h) {
  calmon_DaemonHealth m{};
  copy_to(m.sensor_id, h.sensor_id);
  m.time_ns = h.time_ns;
  m.uptime_s = h.uptime_s;
  m.ins_rate_hz = h.ins_rate_hz;
  m.returns_rate_hz = h.returns_rate_hz;
  m.ins_received = h.ins_received;
  m.returns_received = h.returns_received;
  m.returns_processed = h.returns_processed;
  m.dropped_invalid = h.dropped_invalid;
  m.dropped_not_surface = h.dropped_not_surface;
  m.dropped_outside_ins = h.dropped_outside_ins;
  m.dropped_ins_gap = h.dropped_ins_gap;
  m.dropped_late = h.dropped_late;
  m.dropped_duplicate = h.dropped_duplicate;
  m.dropped_overflow = h.dropped_overflow;
  m.dropped_decimated = h.dropped_decimated;
  m.samples_lost = h.samples_lost;
  m.samples_rejected = h.samples_rejected;
  m.queue_depth = h.queue_depth;
  m.queue_capacity = h.queue_capacity;
  m.ins_publishers = h.ins_publishers;
  m.returns_publishers = h.returns_publishers;
  copy_to(m.sortie_id, h.sortie_id);
  check(dds_write(impl_->health_writer.get(), &m), "write health");
}

// ---------------------------------------------------------------------------------------------

struct CalibrationSubscriber::Impl {
  Callbacks cb;
  Entity est_topic, alert_topic, health_topic, est_reader, alert_reader, health_reader;

  static void on_estimate(dds_entity_t r, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_all<calmon_CalibrationEstimate>(r, [self](const calmon_CalibrationEstimate& m) {
      EstimateMessage e;
      e.sensor_id = bounded(m.sensor_id, sizeof m.sensor_id);
      e.time_ns = m.time_ns;
      e.window_s = m.window_s;
      e.blocks_used = m.blocks_used;
      e.blocks_excluded = m.blocks_excluded;
      e.returns_used = m.returns_used;
      e.returns_rejected = m.returns_rejected;
      e.sigma0_squared = m.sigma0_squared;
      e.tpu_horizontal_m = m.tpu_horizontal_m;
      e.tpu_vertical_m = m.tpu_vertical_m;
      e.joint_chi2 = m.joint_chi2;
      e.joint_dof = m.joint_dof;
      e.joint_threshold = m.joint_threshold;
      for (int i = 0; i < kNumParams; ++i) {
        const calmon_ParameterEstimate& q = m.parameters[i];
        e.parameters[static_cast<std::size_t>(i)] = {q.estimated, q.observable, q.value, q.sigma, q.reference,
                                                     q.reference_sigma, q.tolerance, q.statistic, from_idl(q.state)};
      }
      e.advice = bounded(m.advice, sizeof m.advice);
      e.valid = m.valid;
      e.calibrated = m.calibrated;
      e.roughness_m = m.roughness_m;
      for (std::size_t k = 0; k < e.blocks_excluded_by_reason.size(); ++k) e.blocks_excluded_by_reason[k] = m.blocks_excluded_by_reason[k];
      e.changes_detected = m.changes_detected;
      e.data_problem = bounded(m.data_problem, sizeof m.data_problem);
      e.data_advice = bounded(m.data_advice, sizeof m.data_advice);
      if (self->cb.estimate) self->cb.estimate(std::move(e));
    });
  }
  static void on_alert(dds_entity_t r, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_all<calmon_DriftAlert>(r, [self](const calmon_DriftAlert& m) {
      AlertMessage a;
      a.sensor_id = bounded(m.sensor_id, sizeof m.sensor_id);
      const auto p = param_from_name(bounded(m.parameter, sizeof m.parameter));
      if (!p) return;
      a.alert.param = *p;
      a.alert.time_ns = m.time_ns;
      a.alert.level = from_idl(m.level);
      a.alert.previous = from_idl(m.previous);
      a.alert.estimate = m.estimate;
      a.alert.sigma = m.sigma;
      a.alert.reference = m.reference;
      a.alert.reference_sigma = m.reference_sigma;
      a.alert.tolerance = m.tolerance;
      a.alert.bound = m.bound;
      a.alert.statistic = m.statistic;
      a.alert.vertical_effect_m = m.vertical_effect_m;
      a.alert.message = bounded(m.message, sizeof m.message);
      if (self->cb.alert) self->cb.alert(std::move(a));
    });
  }
  static void on_health(dds_entity_t r, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_all<calmon_DaemonHealth>(r, [self](const calmon_DaemonHealth& m) {
      HealthMessage h;
      h.sensor_id = bounded(m.sensor_id, sizeof m.sensor_id);
      h.time_ns = m.time_ns;
      h.uptime_s = m.uptime_s;
      h.ins_rate_hz = m.ins_rate_hz;
      h.returns_rate_hz = m.returns_rate_hz;
      h.ins_received = m.ins_received;
      h.returns_received = m.returns_received;
      h.returns_processed = m.returns_processed;
      h.dropped_invalid = m.dropped_invalid;
      h.dropped_not_surface = m.dropped_not_surface;
      h.dropped_outside_ins = m.dropped_outside_ins;
      h.dropped_ins_gap = m.dropped_ins_gap;
      h.dropped_late = m.dropped_late;
      h.dropped_duplicate = m.dropped_duplicate;
      h.dropped_overflow = m.dropped_overflow;
      h.dropped_decimated = m.dropped_decimated;
      h.samples_lost = m.samples_lost;
      h.samples_rejected = m.samples_rejected;
      h.queue_depth = m.queue_depth;
      h.queue_capacity = m.queue_capacity;
      h.ins_publishers = m.ins_publishers;
      h.returns_publishers = m.returns_publishers;
      h.sortie_id = bounded(m.sortie_id, sizeof m.sortie_id);
      if (self->cb.health) self->cb.health(std::move(h));
    });
  }
};

CalibrationSubscriber::CalibrationSubscriber(Participant& p, const TransportOptions& o, Callbacks cb)
    : impl_(std::make_unique<Impl>()) {
  impl_->cb = std::move(cb);
  const dds_entity_t pp = p.handle();
  impl_->est_topic = make_topic(pp, &calmon_CalibrationEstimate_desc, o.topics.estimate);
  impl_->alert_topic = make_topic(pp, &calmon_DriftAlert_desc, o.topics.alert);
  impl_->health_topic = make_topic(pp, &calmon_DaemonHealth_desc, o.topics.health);
  impl_->est_reader = make_reader(pp, impl_->est_topic.get(), make_qos(true, 1, false), &Impl::on_estimate, impl_.get(),
                                  "create estimate reader");
  impl_->alert_reader = make_reader(pp, impl_->alert_topic.get(), make_qos(true, 1, true), &Impl::on_alert, impl_.get(),
                                    "create alert reader");
  impl_->health_reader = make_reader(pp, impl_->health_topic.get(), make_qos(true, 1, false), &Impl::on_health,
                                     impl_.get(), "create health reader");
}

CalibrationSubscriber::~CalibrationSubscriber() {
  impl_->est_reader.reset();
  impl_->alert_reader.reset();
  impl_->health_reader.reset();
}

}  // namespace calmon::transport
