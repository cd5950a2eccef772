// transport/: the checks every received sample goes through (without DDS), then the endpoints
// over a real Cyclone DDS on loopback: hostile times and other sensors' samples are counted and
// kept out, and every received message names the participant that wrote it.
#include "calmon/transport/bus.hpp"
#include "calmon/transport/validation.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <mutex>
#include <string>
#include <thread>

namespace calmon::transport {
namespace {

TEST(Validation, BatchShapeAndTimeBase) {
  EXPECT_EQ(batch_problem({0, 10, 10, 10, 10}, 100), nullptr);
  EXPECT_NE(batch_problem({0, 101, 101, 101, 101}, 100), nullptr);
  EXPECT_NE(batch_problem({0, 10, 9, 10, 10}, 100), nullptr);
  EXPECT_NE(batch_problem({0, 10, 10, 10, 11}, 100), nullptr);
  EXPECT_EQ(batch_problem({kMaxAbsTimeNs, 1, 1, 1, 1}, 100), nullptr);
  EXPECT_NE(batch_problem({kMaxAbsTimeNs + 1, 1, 1, 1, 1}, 100), nullptr);
  EXPECT_NE(batch_problem({INT64_MIN, 1, 1, 1, 1}, 100), nullptr);
}

TEST(Validation, InsStatusAndPhysics) {
  InsSample s;
  s.time_ns = 1'000'000'000;
  s.position = {0.8, 0.1, 400.0};
  EXPECT_EQ(ins_problem(s, 0), nullptr);
  EXPECT_NE(ins_problem(s, 1), nullptr);
  s.roll_rad = 1e300;
  EXPECT_NE(ins_problem(s, 0), nullptr);
  s.roll_rad = 0;
  s.position.latitude_rad = std::nan("");
  EXPECT_NE(ins_problem(s, 0), nullptr);
  s.position.latitude_rad = 0.8;
  s.time_ns = INT64_MIN;
  EXPECT_NE(ins_problem(s, 0), nullptr);
}

TEST(Validation, ReceivedTextIsMadePrintable) {
  EXPECT_EQ(printable("boresight_roll DRIFT: +0.05 deg"), "boresight_roll DRIFT: +0.05 deg");
  // Clear the screen, set the window title, return to the start of the line, ring the bell.
  EXPECT_EQ(printable("\x1b[2J\x1b]0;owned\x07ok\rX"), "?[2J?]0;owned?ok?X");
  EXPECT_EQ(printable("\xc2\x9b" "31m"), "??31m");           // the 8-bit CSI (a C1 control)
  EXPECT_EQ(printable("0.05\xc2\xb0 \xe2\x89\xa4 1\xcf\x83"), "0.05\xc2\xb0 \xe2\x89\xa4 1\xcf\x83");  // degree, <=, sigma
  EXPECT_EQ(printable("\xff\xfe\xe2\x89"), "????");          // not UTF-8, a cut sequence
  EXPECT_EQ(printable(std::string("a\0b", 3)), "a?b");
}

TEST(Validation, StreamTimesAreKeptPerSensor) {
  StreamTimes t(1'000'000'000, 10'000'000'000, 3);
  const std::int64_t t0 = 1'400'000'000'000'000'000;
  for (int k = 0; k < 3; ++k) t.check("a", t0 + k);
  for (int k = 0; k < 3; ++k) t.check("b", t0 + 3'600'000'000'000 + k);  // another clock, an hour on
  EXPECT_EQ(t.check("a", t0 + 10), TimeConsensus::Verdict::accept);
  EXPECT_EQ(t.check("b", t0 + 3'600'000'000'010), TimeConsensus::Verdict::accept);
  EXPECT_EQ(t.check("a", t0 + 3'600'000'000'010), TimeConsensus::Verdict::outlier);
  t.reset();
  EXPECT_EQ(t.check("a", t0), TimeConsensus::Verdict::pending);
}

// --- over DDS ---------------------------------------------------------------------------

// This test's own range of DDS domains (the end-to-end tests have theirs).
std::uint32_t test_domain() { return 170 + static_cast<std::uint32_t>(::getpid() % 40); }

template <class Pred>
bool wait_until(Pred p, double timeout_s = 10.0) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < end) {
    if (p()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return p();
}

TEST(Dds, HostileTimesAndOtherSensorsAreKeptOutAndCounted) {
  TransportOptions o;
  o.domain_id = test_domain();
  o.topics = TopicNames::with_prefix("calmon_test");
  o.returns_filter = "lidar0";
  Participant pp(o.domain_id);
  std::mutex mu;
  std::vector<std::int64_t> ins_times, batch_times;
  SensorSubscriber sub(pp, o,
                       {[&](const std::string&, const InsSample& s) {
                          std::lock_guard lk(mu);
                          ins_times.push_back(s.time_ns);
                        },
                        [&](const std::string&, std::vector<ReturnSample>& b) {
                          std::lock_guard lk(mu);
                          batch_times.push_back(b.front().time_ns);
                          b.clear();
                          return true;
                        }});
  Participant peer(o.domain_id);
  SensorPublisher ins(peer, o, "ins0", Stream::ins), lidar(peer, o, "lidar0", Stream::returns),
      other(peer, o, "lidar9", Stream::returns);
  ASSERT_TRUE(ins.wait_for_subscriber(10.0));
  ASSERT_TRUE(lidar.wait_for_subscriber(10.0));
  ASSERT_TRUE(other.wait_for_subscriber(10.0));
  const std::int64_t t0 = 1'400'000'000'000'000'000, dt = 5'000'000;  // 200 Hz
  const std::int64_t far = 3'900'000'000'000'000'000;                 // 80 years on
  InsSample s;
  s.position = {0.8, 0.1, 400.0};
  auto send_ins = [&](std::int64_t t) {
    s.time_ns = t;
    ins.publish(s);
  };
  auto send_batch = [&](SensorPublisher& p, std::int64_t t) {
    std::vector<ReturnSample> b(50, ReturnSample{t, 400.0, 0.2, kFlagWaterSurface});
    for (std::size_t k = 0; k < b.size(); ++k) b[k].time_ns = t + static_cast<std::int64_t>(k) * 1000;
    p.publish(t, b);
  };
  send_ins(far);  // first of all: it must not become the INS stream's time
  send_batch(lidar, far);
  for (int k = 0; k < 100; ++k) {
    send_ins(t0 + k * dt);
    if (k % 5 == 0) send_batch(lidar, t0 + k * dt);
    if (k == 50) {
      send_ins(far);           // and in the middle
      send_batch(lidar, far);
      send_batch(other, t0 + k * dt);  // another sensor's returns
    }
  }
  const auto& c = sub.counters();
  ASSERT_TRUE(wait_until([&] { return c.ins_received >= 102 && c.batches_received >= 22 + 1; }))
      << c.ins_received << " INS, " << c.batches_received << " batches";
  std::lock_guard lk(mu);
  // Delivered: the real INS stream after its ten confirming samples, the real returns after theirs.
  EXPECT_EQ(ins_times.size(), 100u - 9u);
  EXPECT_EQ(batch_times.size(), 20u - 9u);
  for (auto t : ins_times) EXPECT_LT(t, t0 + 100 * dt);
  for (auto t : batch_times) EXPECT_LT(t, t0 + 100 * dt);
  EXPECT_EQ(c.time_outliers, 2u);  // the mid-stream pair (INS and batch)
  EXPECT_EQ(c.time_unconfirmed, 2u + 9u + 9u);  // the first pair, then the start of each stream
  EXPECT_EQ(c.other_sensor, 1u);
  EXPECT_EQ(sub.last_other_sensor(), "lidar9");
}

// A Cyclone configuration naming an interface this machine lacks (the aircraft LAN's eth1 on a
// laptop) fails with the interface's name and the interfaces there are, not Cyclone's bare
// "Error"; the shipped loopback configuration works.
TEST(Dds, AMissingNetworkInterfaceIsNamed) {
  const char* saved = std::getenv("CYCLONEDDS_URI");
  const std::string keep = saved != nullptr ? saved : "";
  char path[] = "/tmp/calmon-cdds-XXXXXX";
  const int fd = mkstemp(path);
  ASSERT_GE(fd, 0);
  const std::string xml = R"(<CycloneDDS><Domain Id="any"><General><Interfaces>
      <NetworkInterface name="calmon-nosuch0" priority="default"/></Interfaces></General></Domain></CycloneDDS>)";
  ASSERT_EQ(::write(fd, xml.data(), xml.size()), static_cast<ssize_t>(xml.size()));
  ::close(fd);
  ::setenv("CYCLONEDDS_URI", (std::string("file://") + path).c_str(), 1);
  std::string what;
  try {
    Participant p(208);
  } catch (const TransportError& e) {
    what = e.what();
  }
  if (saved != nullptr) {
    ::setenv("CYCLONEDDS_URI", keep.c_str(), 1);
  } else {
    ::unsetenv("CYCLONEDDS_URI");
  }
  ::unlink(path);
  EXPECT_NE(what.find("names the network interface 'calmon-nosuch0', which this machine does not have"),
            std::string::npos) << what;
  EXPECT_NE(what.find("lo"), std::string::npos) << what;  // the interfaces up here include loopback
}

TEST(Dds, EveryMessageNamesItsWriter) {
  TransportOptions o;
  o.domain_id = test_domain();
  o.topics = TopicNames::with_prefix("calmon_test_writer");
  Participant console(o.domain_id);
  std::mutex mu;
  std::vector<AlertMessage> alerts;
  std::vector<HealthMessage> health;
  CalibrationSubscriber sub(console, o,
                            {[](EstimateMessage&&) {},
                             [&](AlertMessage&& a) {
                               std::lock_guard lk(mu);
                               alerts.push_back(std::move(a));
                             },
                             [&](HealthMessage&& h) {
                               std::lock_guard lk(mu);
                               health.push_back(std::move(h));
                             }});
  Participant daemon_pp(o.domain_id), forger_pp(o.domain_id);
  CalibrationPublisher daemon(daemon_pp, o), forger(forger_pp, o);
  HealthMessage h;
  h.sensor_id = "lidar0";
  AlertMessage a;
  a.sensor_id = "lidar0";
  a.alert.message = "real";
  AlertMessage f = a;
  f.alert.message = "forged";
  // Transient-local alerts reach a reader matched late; health is volatile: repeat until seen.
  ASSERT_TRUE(wait_until([&] {
    daemon.publish(h);
    std::lock_guard lk(mu);
    return !health.empty();
  }));
  daemon.publish(a);
  forger.publish(f);
  ASSERT_TRUE(wait_until([&] {
    std::lock_guard lk(mu);
    return alerts.size() >= 2;
  }));
  std::lock_guard lk(mu);
  std::string real, forged;
  for (const auto& x : alerts) (x.alert.message == "real" ? real : forged) = x.writer;
  EXPECT_EQ(real.size(), 32u);  // a GUID prefix and entity id, in hex
  EXPECT_EQ(real, health.front().writer);
  EXPECT_NE(forged, real);
  EXPECT_FALSE(forged.empty());
}

}  // namespace
}  // namespace calmon::transport
