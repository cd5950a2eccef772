#include "calmon/config.hpp"

#include <gtest/gtest.h>

#include <numbers>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

std::string error_of(const std::string& text) {
  try {
    parse_config(text, "test.toml");
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}

TEST(Config, EmbeddedDefaultEqualsTheBuiltInDefaults) {
  // The documented default file and the struct's defaults are one configuration.
  Config a = parse_config(default_config_text(), "x");
  Config b;
  b.source = a.source;
  EXPECT_EQ(to_toml(a), to_toml(b));
}

TEST(Config, ReadsUnitsIntoSI) {
  const Config c = parse_config(R"(
[sensor]
nadir_angle_deg = 15.0
[surface]
tilt_prior_sigma_deg = "free"
segment_s = 30
[parameters.lever_arm_x]
estimate = true
reference_m = 1.25
sigma_m = 0.1
[parameters.boresight_yaw]
estimate = false
reference_deg = 0.5
)", "t.toml");
  EXPECT_DOUBLE_EQ(c.nadir_angle_rad, 15.0 * kDeg);
  EXPECT_FALSE(std::isfinite(c.tilt_prior_sigma_rad));
  EXPECT_DOUBLE_EQ(c.segment_s, 30.0);  // an integer is a number too
  EXPECT_TRUE(c.estimate[static_cast<std::size_t>(index(Param::lever_arm_x))]);
  EXPECT_DOUBLE_EQ(c.reference[index(Param::lever_arm_x)], 1.25);
  EXPECT_FALSE(c.estimate[static_cast<std::size_t>(index(Param::boresight_yaw))]);
  EXPECT_DOUBLE_EQ(c.reference[index(Param::boresight_yaw)], 0.5 * kDeg);
}

TEST(Config, ErrorsNameFileLineAndKey) {
  EXPECT_EQ(error_of("[sensor]\nnadir_angle_deg = \"x\"\n"), "test.toml:2:19: sensor.nadir_angle_deg: expected a number");
  EXPECT_EQ(error_of("[surface]\n\nroughnes_m = 0.1\n"), "test.toml:3:14: surface.roughnes_m: unknown key");
  EXPECT_EQ(error_of("[sensor]\nmodel = \"sonar\"\n"),
            "test.toml:2:9: sensor.model: 'sonar' is not one of: palmer, multibeam_fan");
  EXPECT_EQ(error_of("[sensor]\nsigma_range_m = -1\n"),
            "test.toml:2:17: sensor.sigma_range_m: value -1 outside [0, 100]");
  EXPECT_NE(error_of("[parameters.boresight_roll]\nreference_m = 0\n").find("use reference_deg"), std::string::npos);
  EXPECT_NE(error_of("[parameters.boresite_roll]\n").find("unknown calibration parameter"), std::string::npos);
  EXPECT_NE(error_of("[sensor\n").find("test.toml:1:"), std::string::npos);
  EXPECT_NE(error_of("[nonsense]\n").find("nonsense: unknown key"), std::string::npos);
}

// Every key is bounded: values the daemon cannot run with (the audit's D9: block_s 1e-10 gave a
// division by zero, health_rate_hz 1e-12 and max_lag_s 1e300 were accepted) are refused with
// file, line and key, and so are identifiers that are not a DDS key or not a safe directory name.
TEST(Config, EveryKeyIsBounded) {
  EXPECT_EQ(error_of("[window]\nblock_s = 1e-10\n"), "test.toml:2:11: window.block_s: value 1e-10 outside [0.05, 60]");
  EXPECT_EQ(error_of("[daemon]\nhealth_rate_hz = 1e-12\n"),
            "test.toml:2:18: daemon.health_rate_hz: value 1e-12 outside [0.01, 100]");
  EXPECT_EQ(error_of("[ins]\nmax_lag_s = 1e300\n"), "test.toml:2:13: ins.max_lag_s: value 1e+300 outside [0.001, 60]");
  EXPECT_NE(error_of("[window]\nwindow_s = 3600\nblock_s = 0.05\n").find("more than 3600 blocks"), std::string::npos);
  EXPECT_NE(error_of("[parameters.boresight_roll]\nreference_deg = 400\n").find("outside [-180, 180]"), std::string::npos);
  EXPECT_NE(error_of("[sensor]\nid = \"a-sensor-id-of-more-than-31-characters\"\n").find("longer than the 31 characters"),
            std::string::npos);
  EXPECT_NE(error_of("[sensor]\nid = \"../../etc\"\n").find("may hold only"), std::string::npos);
  EXPECT_NE(error_of("[dds]\ntopic_prefix = \"a b\"\n").find("topic_prefix"), std::string::npos);
  // The embedded default is within every bound.
  EXPECT_EQ(error_of(std::string(default_config_text())), "");
}

TEST(Config, EffectiveConfigParsesBackToTheSame) {
  Config c = parse_config("[parameters.time_latency]\nestimate = true\nreference_s = 0.002\n", "t");
  const std::string text = to_toml(c);
  Config d = parse_config(text, "t");
  EXPECT_EQ(to_toml(d), text);
}

// The effective configuration prints each number in the shortest form that reads back as the same
// double: what a person wrote (0.049, not 0.049000000000000002), and exact (the parse of the
// printed text gives the same doubles, so printing twice is identical: the test above).
TEST(Config, EffectiveConfigPrintsTheShortestExactNumbers) {
  const Config c = parse_config("[ins]\ncorrelated_sigma_north_m = 0.049\n[parameters.boresight_roll]\n"
                                "tolerance_deg = 0.005\nreference_deg = -1.25e-7\n", "t");
  const std::string text = to_toml(c);
  EXPECT_NE(text.find("correlated_sigma_north_m = 0.049\n"), std::string::npos);
  EXPECT_NE(text.find("tolerance_deg = 0.005\n"), std::string::npos);
  EXPECT_NE(text.find("reference_deg = -1.25e-07\n"), std::string::npos) << text;
  EXPECT_EQ(text.find("00000000"), std::string::npos) << "a binary tail survived";
  EXPECT_EQ(text.find("99999999"), std::string::npos) << "a binary tail survived";
  const Config d = parse_config(text, "t");
  EXPECT_EQ(d.reference[index(Param::boresight_roll)], c.reference[index(Param::boresight_roll)]);
  EXPECT_EQ(d.tolerance[index(Param::boresight_roll)], c.tolerance[index(Param::boresight_roll)]);
}

// Allowed but probably not meant: a reference sigma above the tolerance. The same sentence goes to
// the start-up log and to --check-config (tests/cli_roundtrip.sh); the default has none.
TEST(Config, WarningsNameTheParameterWhoseDriftCannotBeDetected) {
  EXPECT_TRUE(config_warnings(parse_config(default_config_text(), "d")).empty());
  const Config c = parse_config("[parameters.boresight_pitch]\nsigma_deg = 0.5\ntolerance_deg = 0.005\n", "t");
  const auto w = config_warnings(c);
  ASSERT_EQ(w.size(), 1u);
  EXPECT_NE(w[0].find("boresight_pitch"), std::string::npos) << w[0];
  EXPECT_NE(w[0].find("cannot be detected"), std::string::npos) << w[0];
}

TEST(Config, OptionsCarryTheConfiguration) {
  const Config c = parse_config("[parameters.range_bias]\nestimate = true\nsigma_m = 0.5\n", "t");
  const AdjustmentOptions o = adjustment_options(c);
  EXPECT_TRUE(o.estimate[static_cast<std::size_t>(index(Param::range_bias))]);
  EXPECT_DOUBLE_EQ(o.prior_sigma[index(Param::range_bias)], 0.5);
  EXPECT_EQ(preparation_options(c).segment_ns, 10'000'000'000);
}

}  // namespace
}  // namespace calmon
