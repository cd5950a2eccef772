// The daemon over DDS on this machine: end-to-end throughput without loss, against the raw
// Cyclone throughput of the same sample type in the same run; the latency from the block that
// decides to the alert on DDS; the daemon's RSS.   bench_dds <build dir> [seconds of data]
#include "calmon/simulator.hpp"
#include "calmon/transport/bus.hpp"
#include "machine.hpp"

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <numbers>
#include <string>
#include <thread>

using namespace calmon;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

namespace {

struct Data {
  std::vector<InsSample> ins;
  std::vector<ReturnSample> returns;
};

Data make_data(double seconds, double rate_hz, double step_at_s, double step_deg, std::uint64_t seed) {
  sim::Scenario sc;
  sc.pulse_rate_hz = rate_hz;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.sea = sim::SeaState::wind_sea(0.2);
  sc.seed = seed;
  sc.lines = {sim::production_line(0.0, seconds, 0.3)};
  if (step_deg != 0) sc.changes = {{Param::boresight_roll, step_at_s, step_deg * std::numbers::pi / 180.0, 0.0}};
  const sim::SimulatedSortie s = sim::simulate(sc);
  return {s.ins, s.returns};
}

transport::TransportOptions options(std::uint32_t domain) {
  transport::TransportOptions o;
  o.domain_id = domain;
  return o;
}

// The raw runs' own topics (the same types): the daemon, running during the second, never sees
// them.
transport::TransportOptions raw_options(std::uint32_t domain) {
  transport::TransportOptions o = options(domain);
  o.topics = transport::TopicNames::with_prefix("calmon_bench_raw");
  return o;
}

// Publishes INS and 1000-return batches in time order; pace 0 = as fast as flow control allows.
// on_batch(t_end_ns) is told the sensor time each batch completes, just before the batch is handed
// to DDS: the daemon's answer can come back before publish() returns to a thread that a busy host
// has descheduled, and the latency then counts the publish call too (conservative).
template <class F>
std::size_t publish(transport::SensorPublisher& lidar, transport::SensorPublisher& ins, const Data& d, double speed, F&& on_batch) {
  std::size_t i = 0, r = 0, sent = 0;
  std::vector<ReturnSample> batch;
  const auto wall0 = Clock::now();
  const std::int64_t t0 = d.returns.front().time_ns;
  while (r < d.returns.size()) {
    batch.assign(d.returns.begin() + static_cast<long>(r), d.returns.begin() + static_cast<long>(std::min(r + 1000, d.returns.size())));
    r += batch.size();
    const std::int64_t end = batch.back().time_ns;
    while (i < d.ins.size() && d.ins[i].time_ns <= end + 50'000'000) ins.publish(d.ins[i++]);
    if (speed > 0) std::this_thread::sleep_until(wall0 + std::chrono::nanoseconds(static_cast<std::int64_t>(static_cast<double>(end - t0) / speed)));
    on_batch(end);
    lidar.publish(batch.front().time_ns, batch);
    sent += batch.size();
  }
  while (i < d.ins.size()) ins.publish(d.ins[i++]);
  return sent;
}

// One raw run: its rate, what it took, and the CPU by thread of the subscriber and the publisher.
struct RawRun {
  double rate = 0;
  std::uint64_t got = 0;
  std::map<std::string, double> subscriber_cpu, publisher_cpu;  // CPU seconds while it ran, by thread
};

double total(const std::map<std::string, double>& cpu) {
  double t = 0;
  for (const auto& [name, s] : cpu) t += s;
  return t;
}

// "0.41 CPU s per M returns (calmond 0.30, recvUC 0.08)": the threads that took 1 % or more.
std::string per_million(const std::map<std::string, double>& cpu, double returns) {
  const double m = returns / 1e6, all = total(cpu);
  char b[96];
  std::snprintf(b, sizeof b, "%.3f CPU s per M returns", all / m);
  std::string s = b, parts;
  std::vector<std::pair<double, std::string>> by;
  for (const auto& [name, t] : cpu) by.emplace_back(t, name);
  std::sort(by.rbegin(), by.rend());
  for (const auto& [t, name] : by) {
    if (t < 0.01 * all) break;
    std::snprintf(b, sizeof b, "%s%s %.3f", parts.empty() ? "" : ", ", name.c_str(), t / m);
    parts += b;
  }
  return parts.empty() ? s : s + " (" + parts + ")";
}

// Raw Cyclone: a subscriber process that only takes, validates and counts, fed by this process
// as fast as flow control allows. The process is forked before this one starts DDS (Cyclone's
// threads do not survive a fork) and measures `runs` times, each when told to.
class RawSubscriber {
 public:
  RawSubscriber(std::uint32_t domain, std::size_t returns, int runs) : domain_(domain) {
    int res[2], go[2];
    if (pipe(res) != 0 || pipe(go) != 0) return;
    pid_ = fork();
    if (pid_ == 0) {
      close(res[0]);
      close(go[1]);
      for (int k = 0; k < runs; ++k) {
        char c;
        if (read(go[0], &c, 1) != 1) _exit(1);
        const RawRun r = take(returns);
        if (!send(res[1], r)) _exit(1);
      }
      _exit(0);
    }
    close(res[1]);
    close(go[0]);
    result_fd_ = res[0];
    go_fd_ = go[1];
  }
  ~RawSubscriber() {
    if (go_fd_ >= 0) close(go_fd_);
    if (result_fd_ >= 0) close(result_fd_);
    if (pid_ > 0) waitpid(pid_, nullptr, 0);
  }

  RawRun run(const Data& data) {
    RawRun r;
    if (pid_ <= 0 || write(go_fd_, "g", 1) != 1) return r;
    transport::Participant p(domain_);
    transport::SensorPublisher lidar(p, raw_options(domain_), "lidar0", transport::Stream::returns),
        ins(p, raw_options(domain_), "ins0", transport::Stream::ins);
    lidar.wait_for_subscriber(10.0);
    const auto pub0 = bench::thread_cpu_seconds(0);
    publish(lidar, ins, data, 0.0, [](std::int64_t) {});
    if (!receive(result_fd_, r)) return {};
    r.publisher_cpu = bench::cpu_between(pub0, bench::thread_cpu_seconds(0));
    return r;
  }

 private:
  // The result through the pipe: rate, count, and the subscriber's CPU by thread (names of up
  // to 15 characters, as the kernel keeps them).
  struct ThreadCpu {
    char name[16];
    double seconds;
  };
  static bool send(int fd, const RawRun& r) {
    const std::uint32_t k = static_cast<std::uint32_t>(r.subscriber_cpu.size());
    if (write(fd, &r.rate, sizeof r.rate) < 0 || write(fd, &r.got, sizeof r.got) < 0 || write(fd, &k, sizeof k) < 0) return false;
    for (const auto& [name, t] : r.subscriber_cpu) {
      ThreadCpu c{};
      std::snprintf(c.name, sizeof c.name, "%s", name.c_str());
      c.seconds = t;
      if (write(fd, &c, sizeof c) < 0) return false;
    }
    return true;
  }
  static bool receive(int fd, RawRun& r) {
    std::uint32_t k = 0;
    if (read(fd, &r.rate, sizeof r.rate) != sizeof r.rate || read(fd, &r.got, sizeof r.got) != sizeof r.got ||
        read(fd, &k, sizeof k) != sizeof k) {
      return false;
    }
    for (std::uint32_t i = 0; i < k; ++i) {
      ThreadCpu c{};
      if (read(fd, &c, sizeof c) != sizeof c) return false;
      c.name[15] = '\0';
      r.subscriber_cpu[c.name] += c.seconds;
    }
    return true;
  }

  // In the child: the subscriber's CPU is taken while its threads live (Cyclone's go with the
  // participant).
  RawRun take(std::size_t returns) const {
    const auto cpu0 = bench::thread_cpu_seconds(0);
    transport::Participant p(domain_);
    std::atomic<std::uint64_t> n{0};
    Clock::time_point first{}, last{};
    std::mutex mu;
    transport::SensorSubscriber sub(p, raw_options(domain_), {nullptr, [&](const std::string&, std::vector<ReturnSample>& b) {
                                                                std::lock_guard lk(mu);
                                                                if (n == 0) first = Clock::now();
                                                                n += b.size();
                                                                last = Clock::now();
                                                                return true;
                                                              }});
    const auto end = Clock::now() + std::chrono::seconds(120);
    // All but the nine batches with which the stream establishes its time.
    while (n < returns - 9 * 1000 && Clock::now() < end) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    std::lock_guard lk(mu);
    const double secs = std::chrono::duration<double>(last - first).count();
    RawRun r{secs > 0 ? static_cast<double>(n) / secs : 0.0, n, {}, {}};
    r.subscriber_cpu = bench::cpu_between(cpu0, bench::thread_cpu_seconds(0));
    return r;
  }

  std::uint32_t domain_;
  pid_t pid_ = -1;
  int result_fd_ = -1, go_fd_ = -1;
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: bench_dds <build dir> [seconds of data] [daemon.estimator_threads]\n");
    return 2;
  }
  const fs::path build = argv[1];
  const double seconds = argc > 2 ? std::atof(argv[2]) : 300.0;
  const int threads = argc > 3 ? std::atoi(argv[3]) : 2;
  const fs::path src = fs::path(CALMON_SOURCE_DIR);
  if (!std::getenv("CYCLONEDDS_URI")) setenv("CYCLONEDDS_URI", ("file://" + (src / "deploy/cyclonedds/loopback.xml").string()).c_str(), 1);
  const std::uint32_t domain = 210 + static_cast<std::uint32_t>(getpid() % 20);  // not the tests' domains
  std::printf("calmon DDS benchmark\nmachine: %s\n", bench::machine_description().c_str());
  bench::print_host("before");
  const Data data = make_data(seconds, 10'000.0, 0.0, 0.0, 1);
  std::printf("data: %.0f s of a 10 kHz production line: %zu returns in 1000-return batches, %zu INS solutions\n\n", seconds,
              data.returns.size(), data.ins.size());

  // 1. Raw Cyclone; measured again right after the daemon's run (2.), since the host's hour moves
  // both.
  RawSubscriber raw(domain, data.returns.size(), 2);
  const RawRun raw1 = raw.run(data);
  if (raw1.rate <= 0) return 1;
  std::printf("raw Cyclone, same sample type, two processes: %.2f M returns/s (%llu of %zu received)\n", raw1.rate / 1e6,
              static_cast<unsigned long long>(raw1.got), data.returns.size());

  // 2. Through the daemon.
  const fs::path dir = fs::temp_directory_path() / ("calmon_bench_dds_" + std::to_string(getpid()));
  fs::create_directories(dir);
  {
    std::ofstream c(dir / "calmon.toml");
    c << "[sensor]\nid = \"lidar0\"\n[dds]\ndomain_id = " << domain << "\n[daemon]\nlog_dir = \"" << (dir / "logs").string()
      << "\"\nqueue_returns = 10000000\nhealth_rate_hz = 100.0\nestimator_threads = " << threads << "\n[surface]\nroughness_m = 0.05\n";
    for (const char* p : {"boresight_roll", "boresight_pitch", "boresight_yaw"}) c << "[parameters." << p << "]\nsigma_deg = 0.001\n";
  }
  const pid_t daemon = fork();
  if (daemon == 0) {
    const std::string exe = (build / "daemon/calmond").string(), cfg = (dir / "calmon.toml").string();
    execl(exe.c_str(), exe.c_str(), "-c", cfg.c_str(), "--sortie-id", "bench", static_cast<char*>(nullptr));
    _exit(127);
  }
  transport::Participant p(domain);
  std::mutex mu;
  transport::HealthMessage health;
  std::map<std::int64_t, Clock::time_point> published_at;  // block end (sensor time) -> wall time
  std::vector<double> latencies;
  std::size_t drift_alerts = 0;
  transport::CalibrationSubscriber mon(
      p, options(domain),
      {nullptr,
       [&](transport::AlertMessage&& a) {
         if (a.alert.level != ParamState::drift) return;
         std::lock_guard lk(mu);
         ++drift_alerts;
         // The block that decided ends at the alert's time: its last return went out at...
         auto it = published_at.lower_bound(a.alert.time_ns);
         if (it != published_at.end()) latencies.push_back(std::chrono::duration<double>(Clock::now() - it->second).count());
       },
       [&](transport::HealthMessage&& h) {
         std::lock_guard lk(mu);
         health = std::move(h);
       }});
  transport::SensorPublisher lidar(p, options(domain), "lidar0", transport::Stream::returns),
        ins(p, options(domain), "ins0", transport::Stream::ins);
  lidar.wait_for_subscriber(10.0);
  const auto daemon_cpu0 = bench::thread_cpu_seconds(daemon), self_cpu0 = bench::thread_cpu_seconds(0);
  const auto t0 = Clock::now();
  const std::size_t sent = publish(lidar, ins, data, 0.0, [](std::int64_t) {});
  const double publish_s = std::chrono::duration<double>(Clock::now() - t0).count();
  // Wait until the daemon has taken everything and emptied its queue (all but the nine batches
  // with which each stream establishes its time).
  const std::size_t expected = sent - 9 * 1000;
  double done_s = 0;
  for (int k = 0; k < 24000; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
    std::lock_guard lk(mu);
    if (health.returns_processed >= expected) {
      done_s = std::chrono::duration<double>(Clock::now() - t0).count();
      break;
    }
  }
  const auto daemon_cpu = bench::cpu_between(daemon_cpu0, bench::thread_cpu_seconds(daemon));
  const auto self_cpu = bench::cpu_between(self_cpu0, bench::thread_cpu_seconds(0));
  transport::HealthMessage h;
  {
    std::lock_guard lk(mu);
    h = health;
  }
  // Health comes 100 times a second: the end is known to 10 ms (polled every 5 ms); the publish
  // time is exact.
  std::printf("through calmond (daemon.estimator_threads = %d): %zu returns published in %.2f s (%.2f M returns/s), %llu taken and processed within %.2f s "
              "(%.2f M returns/s at least); refused %llu, DDS samples lost %llu, invalid %llu, aligner overflow %llu, "
              "outside INS %llu\n",
              threads, sent, publish_s, static_cast<double>(sent) / publish_s / 1e6, static_cast<unsigned long long>(h.returns_processed),
              done_s,
              done_s > 0 ? static_cast<double>(sent) / done_s / 1e6 : 0.0,
              static_cast<unsigned long long>(h.dropped_decimated), static_cast<unsigned long long>(h.samples_lost),
              static_cast<unsigned long long>(h.dropped_invalid), static_cast<unsigned long long>(h.dropped_overflow),
              static_cast<unsigned long long>(h.dropped_outside_ins));
  const RawRun raw2 = raw.run(data);
  std::printf("raw Cyclone again, right after: %.2f M returns/s (%llu of %zu received)\n", raw2.rate / 1e6,
              static_cast<unsigned long long>(raw2.got), data.returns.size());
  // Against the mean of the two raw runs, and the range against each.
  const double raw_mean = raw2.rate > 0 ? 0.5 * (raw1.rate + raw2.rate) : raw1.rate;
  const double processed = done_s > 0 ? static_cast<double>(sent) / done_s : 0.0, published = static_cast<double>(sent) / publish_s;
  std::printf("ratio to raw Cyclone of the same type (mean of the two runs): %.2f end to end (processed), %.2f at the DDS intake "
              "(published); end to end against each run %.2f and %.2f\n",
              processed / raw_mean, published / raw_mean, processed / raw1.rate, raw2.rate > 0 ? processed / raw2.rate : 0.0);
  // CPU per return, which the host's other tenants move less than a rate: on two cores the
  // publisher, Cyclone's threads and calmond share what there is.
  const auto n = static_cast<double>(sent);
  std::printf("CPU, the daemon's run: calmond %s; its publisher %s\n", per_million(daemon_cpu, n).c_str(),
              per_million(self_cpu, n).c_str());
  for (const RawRun* r : {&raw1, &raw2}) {
    if (r->rate <= 0) continue;
    std::printf("CPU, raw Cyclone's run %d: the subscriber %s; its publisher %s\n", r == &raw1 ? 1 : 2,
                per_million(r->subscriber_cpu, n).c_str(), per_million(r->publisher_cpu, n).c_str());
  }

  // 3. Alert latency, in real time: a 0.1 degree roll step.
  const Data step = make_data(45.0, 10'000.0, 10.0, 0.1, 2);
  Data shifted = step;
  // Five seconds on: within the streams' time consensus (ins.max_time_jump_s), one sortie.
  const std::int64_t shift = data.returns.back().time_ns + 5'000'000'000 - step.returns.front().time_ns;
  for (auto& x : shifted.ins) x.time_ns += shift;
  for (auto& x : shifted.returns) x.time_ns += shift;
  publish(lidar, ins, shifted, 1.0, [&](std::int64_t t) {
    std::lock_guard lk(mu);
    published_at[t] = Clock::now();
  });
  std::this_thread::sleep_for(std::chrono::seconds(2));
  {
    std::lock_guard lk(mu);
    if (latencies.empty()) {
      std::printf("latency: %s\n", drift_alerts == 0 ? "no drift alert in the real-time phase"
                                                      : "a drift alert came, but no published batch holds its time");
    } else {
      std::printf("latency from the deciding block's last return to the drift alert on DDS (real time): %.0f ms\n",
                  latencies.front() * 1e3);
    }
  }
  std::printf("calmond peak RSS: %.0f MiB\n", bench::peak_rss_mib_of(daemon));
  kill(daemon, SIGTERM);
  waitpid(daemon, nullptr, 0);
  fs::remove_all(dir);
  bench::print_host("after");
  return 0;
}
