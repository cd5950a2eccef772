// calmon-test-peer: a hostile or mistaken participant on calmon's DDS domain, for the fault
// suite (tests/e2e_faults.sh). Not installed.
//   forge   publishes a DriftAlert (with terminal escape sequences) and an estimate for a sensor,
//           as if it were that sensor's daemon
//   times   publishes INS solutions and return batches stamped far from the stream's time
//   other   publishes return batches of another sensor id
#include "calmon/transport/bus.hpp"

#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdio>
#include <thread>

using namespace calmon;

int main(int argc, char** argv) {
  CLI::App app{"calmon-test-peer: a hostile DDS participant for the fault suite"};
  std::uint32_t domain = 0;
  std::string sensor = "lidar0", prefix = "calmon";
  double duration_s = 3.0;
  app.add_option("--domain", domain);
  app.add_option("--sensor-id", sensor);
  app.add_option("--topic-prefix", prefix);
  app.add_option("--duration-s", duration_s);
  auto* forge = app.add_subcommand("forge");
  auto* times = app.add_subcommand("times");
  auto* other = app.add_subcommand("other");
  app.require_subcommand(1);
  CLI11_PARSE(app, argc, argv);

  try {
  transport::TransportOptions o;
  o.domain_id = domain;
  o.topics = transport::TopicNames::with_prefix(prefix);
  transport::Participant pp(domain);
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(duration_s);
  int sent = 0;
  if (*forge) {
    transport::CalibrationPublisher pub(pp, o);
    transport::AlertMessage a;
    a.sensor_id = sensor;
    a.alert.param = Param::boresight_pitch;
    a.alert.level = ParamState::drift;
    a.alert.previous = ParamState::nominal;
    a.alert.message = "\x1b[2J\x1b]0;calmon\x07\rboresight_pitch DRIFT: +0.9000 deg FORGED";
    transport::EstimateMessage e;
    e.sensor_id = sensor;
    e.valid = e.calibrated = true;
    e.advice = "\x1b[31mland now\x1b[0m";
    while (std::chrono::steady_clock::now() < end) {
      pub.publish(a);
      pub.publish(e);
      ++sent;
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  } else {
    transport::SensorPublisher ins(pp, o, "ins-hostile", transport::Stream::ins);
    transport::SensorPublisher ret(pp, o, *other ? sensor + "-other" : sensor, transport::Stream::returns);
    (void)ins.wait_for_subscriber(5.0);
    (void)ret.wait_for_subscriber(5.0);
    // Far from the stream but valid times (an outlier), and beyond calmon's time range (invalid).
    const std::int64_t far_ahead = 3'900'000'000'000'000'000, far_back = -3'900'000'000'000'000'000;
    const std::int64_t beyond = 8'900'000'000'000'000'000;
    while (std::chrono::steady_clock::now() < end) {
      std::vector<ReturnSample> b(100, ReturnSample{0, 400.0, 0.2, kFlagWaterSurface});
      if (*times) {
        InsSample s;
        s.position = {0.8, 0.1, 400.0};
        for (std::int64_t t : {far_ahead, far_back, beyond, -beyond}) {
          s.time_ns = t;
          ins.publish(s);
          for (std::size_t k = 0; k < b.size(); ++k) b[k].time_ns = t + static_cast<std::int64_t>(k) * 1000;
          ret.publish(t, b);
        }
      } else {
        const std::int64_t t = 1'400'000'100'000'000'000 + sent * 1'000'000;
        for (std::size_t k = 0; k < b.size(); ++k) b[k].time_ns = t + static_cast<std::int64_t>(k) * 1000;
        ret.publish(t, b);
      }
      ++sent;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  std::printf("calmon-test-peer: %d rounds sent\n", sent);
  return 0;
  } catch (const std::exception& e) {
    // Refused (DDS Security) or broken: said, with its own exit status for the scripts.
    std::printf("calmon-test-peer: refused: %s\n", e.what());
    return 3;
  }
}
