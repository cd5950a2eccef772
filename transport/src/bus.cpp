#include "calmon/transport/bus.hpp"

#include <dds/dds.h>

#include "conversion.hpp"

#include <ifaddrs.h>
#include <net/if.h>

#include <cctype>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <mutex>
#include <optional>
#include <regex>
#include <set>
#include <sstream>
#include <thread>
#include <utility>
#include <vector>

namespace calmon::transport {
namespace {

using detail::bounded;
using detail::copy_to;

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

// Takes up to `max` available samples on loan and hands the valid ones to f(sample, info); f
// returns false to stop taking (the rest stay in the reader).
template <class T, class F>
void take_while(dds_entity_t reader, int max, F&& f) {
  constexpr int kMax = 64;
  const int chunk = std::min(max, kMax);
  for (;;) {
    void* samples[kMax] = {nullptr};
    dds_sample_info_t infos[kMax];
    const dds_return_t n = dds_take(reader, samples, infos, static_cast<std::size_t>(chunk), static_cast<std::uint32_t>(chunk));
    if (n <= 0) return;  // n < 0: an error of the reader; nothing to hand on
    bool go_on = true;
    for (int i = 0; i < n; ++i) {
      if (go_on && infos[i].valid_data) go_on = f(*static_cast<const T*>(samples[i]), infos[i]);
    }
    dds_return_loan(reader, samples, n);
    if (!go_on || n < chunk) return;
  }
}

// The GUID of the participant that wrote a sample, as hex (cached per publication handle).
class WriterNames {
 public:
  std::string of(dds_entity_t reader, dds_instance_handle_t publication) {
    std::lock_guard lk(mu_);
    if (const auto it = names_.find(publication); it != names_.end()) return it->second;
    std::string hex;
    if (dds_builtintopic_endpoint_t* ep = dds_get_matched_publication_data(reader, publication)) {
      char b[3];
      for (unsigned char c : ep->participant_key.v) {
        std::snprintf(b, sizeof b, "%02x", c);
        hex += b;
      }
      dds_builtintopic_free_endpoint(ep);
    }
    if (names_.size() > 1000) names_.clear();
    names_.emplace(publication, hex);
    return hex;
  }

 private:
  std::mutex mu_;
  std::map<dds_instance_handle_t, std::string> names_;
};

std::string interfaces_here() {
  std::set<std::string> names;
  ifaddrs* list = nullptr;
  if (getifaddrs(&list) == 0) {
    for (ifaddrs* a = list; a != nullptr; a = a->ifa_next) {
      if (a->ifa_name != nullptr && (a->ifa_flags & IFF_UP) != 0) names.insert(a->ifa_name);
    }
    freeifaddrs(list);
  }
  std::string out;
  for (const auto& n : names) out += (out.empty() ? "" : ", ") + n;
  return out.empty() ? "none" : out;
}

// The network interfaces a Cyclone configuration names (<NetworkInterface name="..."/>), from
// CYCLONEDDS_URI: a file (file:// or a plain path) or the XML itself; several may be separated
// by commas. A file that cannot be read names nothing here (Cyclone reports it).
std::vector<std::string> configured_interfaces(const char* uri) {
  std::vector<std::string> out;
  if (uri == nullptr) return out;
  std::string text;
  std::string u(uri);
  std::size_t start = 0;
  while (start <= u.size()) {
    const std::size_t comma = u.find(',', start);
    std::string part = u.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    start = comma == std::string::npos ? u.size() + 1 : comma + 1;
    while (!part.empty() && std::isspace(static_cast<unsigned char>(part.front())) != 0) part.erase(part.begin());
    if (part.rfind("file://", 0) == 0) part = part.substr(7);
    if (!part.empty() && part.front() == '<') {
      text += part;
    } else if (!part.empty()) {
      std::ifstream f(part);
      std::ostringstream ss;
      ss << f.rdbuf();
      text += ss.str();
    }
  }
  static const std::regex kInterface(R"re(<NetworkInterface\b[^>]*\bname\s*=\s*"([^"]+)")re");
  for (std::sregex_iterator it(text.begin(), text.end(), kInterface), end; it != end; ++it) out.push_back((*it)[1]);
  return out;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

Participant::Participant(std::uint32_t domain_id) {
  // A configuration naming an interface this machine does not have (the aircraft LAN's on a
  // laptop) is said as such, before Cyclone's bare "Error".
  const char* uri = std::getenv("CYCLONEDDS_URI");
  for (const std::string& name : configured_interfaces(uri)) {
    if (if_nametoindex(name.c_str()) == 0) {
      throw TransportError("the Cyclone DDS configuration (CYCLONEDDS_URI=" + std::string(uri) +
                           ") names the network interface '" + name + "', which this machine does not have; "
                           "the interfaces up here are: " + interfaces_here() +
                           ". Put the sensor LAN's interface in that file (ip link lists them).");
    }
  }
  handle_ = dds_create_participant(domain_id, nullptr, nullptr);
  if (handle_ < 0) {
    throw TransportError("cannot create a DDS participant on domain " + std::to_string(domain_id) + " (Cyclone: " +
                         dds_strretcode(handle_) + "). The Cyclone configuration" +
                         (uri != nullptr ? " (CYCLONEDDS_URI=" + std::string(uri) + ")" : std::string(" (default)")) +
                         " may name a network interface or an element this machine does not have; the interfaces "
                         "up here are: " +
                         interfaces_here() + ". Cyclone's own log says which.");
  }
}

Participant::~Participant() { dds_delete(handle_); }

// ---------------------------------------------------------------------------------------------

struct SensorSubscriber::Impl {
  TransportOptions opt;
  Callbacks cb;
  SubscriberCounters counters;
  StreamTimes ins_times, batch_times;
  mutable std::mutex mu;  // the bookkeeping below
  std::map<std::string, std::uint32_t> last_seq;
  std::string last_other;
  std::mutex take_mu;     // one taker of return batches at a time (listener or resume)
  std::optional<std::pair<std::string, std::vector<ReturnSample>>> held;
  std::atomic<bool> backlog{false};
  Entity ins_topic, ret_topic, ins_reader, ret_reader;

  explicit Impl(const TransportOptions& o)
      : opt(o),
        ins_times(o.max_time_backwards_ns, o.max_time_jump_ns, o.time_jump_confirm),
        batch_times(o.max_time_backwards_ns, o.max_time_jump_ns, o.time_jump_confirm) {}

  bool accept_sensor(const std::string& filter, const std::string& s) {
    if (!filter.empty() && s != filter) {
      ++counters.other_sensor;
      std::lock_guard lk(mu);
      last_other = printable(s);
      return false;
    }
    return true;
  }
  // The stream's time consensus: behind or far ahead is dropped and counted, a confirmed clock
  // jump is counted and accepted.
  bool in_time(StreamTimes& times, const std::string& s, std::int64_t t) {
    std::int64_t jump = 0;
    switch (times.check(s, t, &jump)) {
      case TimeConsensus::Verdict::accept:
        return true;
      case TimeConsensus::Verdict::jump:
        ++counters.time_jumps;
        if (jump < 0) ++counters.time_jumps_back;
        return true;
      case TimeConsensus::Verdict::behind:
        ++counters.time_backwards;
        return false;
      case TimeConsensus::Verdict::outlier:
        ++counters.time_outliers;
        return false;
      case TimeConsensus::Verdict::pending:
        ++counters.time_unconfirmed;
        return false;
    }
    return false;
  }

  static void on_ins(dds_entity_t reader, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_while<calmon_InsSolution>(reader, 64, [self](const calmon_InsSolution& m, const dds_sample_info_t&) {
      self->handle(m);
      return true;
    });
  }
  static void on_returns(dds_entity_t, void* arg) { static_cast<Impl*>(arg)->take_returns(); }

  void handle(const calmon_InsSolution& m) {
    ++counters.ins_received;
    const std::string sensor = bounded(m.sensor_id, sizeof m.sensor_id);
    if (!accept_sensor(opt.ins_filter, sensor)) return;
    const InsSample s = detail::from_idl(m);
    if (ins_problem(s, m.status) != nullptr) {
      ++counters.invalid_ins;
      return;
    }
    if (!in_time(ins_times, sensor, s.time_ns)) return;
    if (cb.ins) cb.ins(sensor, s);
  }

  // Converts one batch; nullopt when it is not for us or not valid as a whole.
  std::optional<std::pair<std::string, std::vector<ReturnSample>>> convert(const calmon_ReturnBatch& m) {
    ++counters.batches_received;
    std::string sensor = bounded(m.sensor_id, sizeof m.sensor_id);
    if (!accept_sensor(opt.returns_filter, sensor)) return std::nullopt;
    if (batch_problem(detail::shape_of(m), opt.max_batch_returns) != nullptr) {
      ++counters.invalid_batches;
      return std::nullopt;
    }
    counters.returns_received += m.range_m._length;
    if (!in_time(batch_times, sensor, m.time_base_ns)) return std::nullopt;
    {
      std::lock_guard lk(mu);
      auto [it, fresh] = last_seq.try_emplace(sensor, m.sequence_number);
      if (!fresh && m.sequence_number > it->second + 1) counters.batch_sequence_gaps += m.sequence_number - it->second - 1;
      if (!fresh) it->second = std::max(it->second, m.sequence_number);
    }
    std::uint64_t invalid = 0;
    std::vector<ReturnSample> out = detail::returns_of(m, opt.max_range_m, invalid);
    counters.invalid_returns += invalid;
    if (out.empty()) return std::nullopt;
    return std::make_pair(std::move(sensor), std::move(out));
  }

  // Hands on the held batch and then the reader's, until the consumer is full.
  void take_returns() {
    std::lock_guard lk(take_mu);
    if (held) {
      if (!cb.returns || !cb.returns(held->first, held->second)) return;
      held.reset();
    }
    backlog = false;
    take_while<calmon_ReturnBatch>(ret_reader.get(), 1, [this](const calmon_ReturnBatch& m, const dds_sample_info_t&) {
      auto batch = convert(m);
      if (!batch || !cb.returns) return true;
      if (cb.returns(batch->first, batch->second)) return true;
      held = std::move(batch);
      backlog = true;
      return false;
    });
  }
};

SensorSubscriber::SensorSubscriber(Participant& p, const TransportOptions& o, Callbacks cb)
    : impl_(std::make_unique<Impl>(o)) {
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
  // Readers first: Cyclone waits for their listener callbacks to finish, so that none runs
  // into a consumer that is going away.
  impl_->ins_reader.reset();
  impl_->ret_reader.reset();
}

const SubscriberCounters& SensorSubscriber::counters() const { return impl_->counters; }

void SensorSubscriber::resume() { impl_->take_returns(); }
bool SensorSubscriber::backlogged() const { return impl_->backlog; }

std::string SensorSubscriber::last_other_sensor() const {
  std::lock_guard lk(impl_->mu);
  return impl_->last_other;
}

void SensorSubscriber::reset_times() {
  impl_->ins_times.reset();
  impl_->batch_times.reset();
}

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
  detail::to_idl(impl_->sensor, s, m);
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
  detail::to_idl(e, m);
  check(dds_write(impl_->est_writer.get(), &m), "write estimate");
}

void CalibrationPublisher::publish(const AlertMessage& a) {
  calmon_DriftAlert m{};
  detail::to_idl(a, m);
  check(dds_write(impl_->alert_writer.get(), &m), "write alert");
}

void CalibrationPublisher::publish(const HealthMessage& h) {
  calmon_DaemonHealth m{};
  detail::to_idl(h, m);
  check(dds_write(impl_->health_writer.get(), &m), "write health");
}

// ---------------------------------------------------------------------------------------------

struct CalibrationSubscriber::Impl {
  Callbacks cb;
  WriterNames writers;
  Entity est_topic, alert_topic, health_topic, est_reader, alert_reader, health_reader;

  static void on_estimate(dds_entity_t r, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_while<calmon_CalibrationEstimate>(r, 64, [self, r](const calmon_CalibrationEstimate& m, const dds_sample_info_t& i) {
      EstimateMessage e = detail::from_idl(m);
      e.writer = self->writers.of(r, i.publication_handle);
      if (self->cb.estimate) self->cb.estimate(std::move(e));
      return true;
    });
  }
  static void on_alert(dds_entity_t r, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_while<calmon_DriftAlert>(r, 64, [self, r](const calmon_DriftAlert& m, const dds_sample_info_t& i) {
      AlertMessage a;
      if (!detail::from_idl(m, a)) return true;
      a.writer = self->writers.of(r, i.publication_handle);
      if (self->cb.alert) self->cb.alert(std::move(a));
      return true;
    });
  }
  static void on_health(dds_entity_t r, void* arg) {
    auto* self = static_cast<Impl*>(arg);
    take_while<calmon_DaemonHealth>(r, 64, [self, r](const calmon_DaemonHealth& m, const dds_sample_info_t& i) {
      HealthMessage h = detail::from_idl(m);
      h.writer = self->writers.of(r, i.publication_handle);
      if (self->cb.health) self->cb.health(std::move(h));
      return true;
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
