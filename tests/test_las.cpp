// LAS input: simulated returns georeferenced with a known calibration and written as LAS 1.2
// (format 1, GeoTIFF keys), 1.3 (format 3) and 1.4 (format 6, WKT), UTM and geographic; read
// back and inverted to the very ranges and scan angles simulated. The files here are written by
// calmon's own write_las (las.hpp) from the ASPRS specification: no independent LAS writer is packaged for Debian 12
// (PDAL, laspy, libLAS and LAStools are not in bookworm; its CloudCompare has no LAS plugin), so
// the test cannot hold the reader to another tool's file, and says so.
#include "calmon/las.hpp"
#include "calmon/simulator.hpp"

#include <GeographicLib/UTMUPS.hpp>
#include <gtest/gtest.h>

#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <numbers>

namespace calmon {
namespace {

namespace fs = std::filesystem;
constexpr double kDeg = std::numbers::pi / 180.0;

struct TempDir {
  fs::path path = fs::temp_directory_path() / ("calmon_test_las_" + std::to_string(::getpid()));
  TempDir() { fs::create_directories(path); }
  ~TempDir() { fs::remove_all(path); }
};

struct Fixture {
  sim::Scenario sc;
  sim::SimulatedSortie s;
  ParamVector truth = ParamVector::Zero();
  std::vector<ReturnSample> used;  // every third return
  std::vector<LasWritePoint> points(int format) const {
    const Trajectory traj(s.ins, 50'000'000);
    return georeference_returns(used, traj, PalmerScanner(sc.nadir_angle_rad), truth, format);
  }
};

// The seed's two lines at 500 Hz, georeferenced with a calibration far from zero (boresight,
// lever arm, latency), as the lidar's own software would with its installed calibration.
Fixture make_fixture() {
  Fixture f;
  f.sc = sim::seed_two_opposite_lines(500.0);
  f.truth[index(Param::boresight_roll)] = 0.2 * kDeg;
  f.truth[index(Param::boresight_pitch)] = -0.1 * kDeg;
  f.truth[index(Param::boresight_yaw)] = 0.5 * kDeg;
  f.truth[index(Param::lever_arm_x)] = 0.6;
  f.truth[index(Param::time_latency)] = 0.002;
  f.sc.truth = f.truth;
  f.s = sim::simulate(f.sc);
  for (std::size_t i = 0; i < f.s.returns.size(); i += 3) f.used.push_back(f.s.returns[i]);
  return f;
}

void expect_recovered(const Fixture& f, const LasConversion& c, const char* what) {
  ASSERT_EQ(c.returns.size(), f.used.size()) << what << ": " << c.not_inverted << " not inverted, " << c.outside_trajectory
                                             << " outside";
  double worst_range = 0, worst_angle = 0;
  for (std::size_t i = 0; i < c.returns.size(); ++i) {
    // GPS time as a double of ~4e8 s keeps 60 ns; the coordinates 0.5 mm (UTM) or 1e-9 degree.
    EXPECT_NEAR(static_cast<double>(c.returns[i].time_ns - f.used[i].time_ns), 0.0, 100.0) << what << " " << i;
    worst_range = std::max(worst_range, std::abs(c.returns[i].range_m - f.used[i].range_m));
    worst_angle = std::max(worst_angle, std::abs(wrap_pi(c.returns[i].scan_angle_rad - f.used[i].scan_angle_rad)));
    EXPECT_EQ(c.returns[i].flags & 1u, f.used[i].flags & 1u) << what << " " << i;
  }
  // 0.5 mm per axis moves the range by under 1 mm and the azimuth by under 1 mm over the
  // cone's ~140 m radius (7e-6 rad); tolerances twice that.
  EXPECT_LT(worst_range, 2e-3) << what;
  EXPECT_LT(worst_angle, 1.5e-5) << what;
  EXPECT_LT(c.max_miss_m_seen, 3e-3) << what;
}

TEST(Las, FormatsOneThreeAndSixInvertToTheSimulatedReturns) {
  TempDir d;
  const Fixture f = make_fixture();
  ASSERT_GT(f.used.size(), 5000u);
  const Trajectory traj(f.s.ins, 50'000'000);
  const PalmerScanner scanner(f.sc.nadir_angle_rad);
  const int epsg = utm_epsg_of(f.points(1)[0].position);
  struct Case {
    int minor, format, epsg;
    bool wkt;
  };
  for (const Case& k : {Case{2, 1, epsg, false}, Case{3, 3, epsg, false}, Case{4, 6, epsg, true}, Case{2, 1, 4979, false}}) {
    std::string stem = "p";  // (appended: g++ 12 warns falsely on "literal" + string here)
    stem += std::to_string(k.minor);
    stem += std::to_string(k.format);
    stem += std::to_string(k.epsg);
    const fs::path file = d.path / (stem + ".las");
    const auto pts = f.points(k.format);
    ASSERT_EQ(pts.size(), f.used.size());
    write_las(file, pts, k.minor, k.format, k.epsg, k.wkt);
    const LasFile las = read_las(file);
    EXPECT_EQ(las.version_minor, k.minor);
    EXPECT_EQ(las.point_format, k.format);
    EXPECT_EQ(las.epsg, k.epsg);
    EXPECT_EQ(las.points_declared, f.used.size());
    const LasConversion c = returns_from_las(las, traj, scanner, f.truth);
    const std::string what = stem;
    expect_recovered(f, c, what.c_str());
  }
  // With a wrong calibration the points are not those of any return: refused, not bent to fit.
  ParamVector wrong = f.truth;
  wrong[index(Param::nadir_angle_offset)] = 0.5 * kDeg;  // the cone 0.5 degree wider: ~4 m off at 450 m
  const LasFile las = read_las(d.path / ("p21" + std::to_string(epsg) + ".las"));
  const LasConversion c = returns_from_las(las, traj, scanner, wrong);
  EXPECT_EQ(c.returns.size(), 0u);
  EXPECT_EQ(c.not_inverted, f.used.size());
  // A time window selects points as the CSV readers do.
  LasOptions sel;
  sel.select.from_ns = f.used[100].time_ns - 1000;  // the file's double times round by up to 60 ns
  sel.select.to_ns = f.used[199].time_ns + 1000;
  EXPECT_EQ(read_las(d.path / ("p21" + std::to_string(epsg) + ".las"), sel).points.size(), 100u);
}

TEST(Las, GpsWeekTimeNeedsTheWeek) {
  TempDir d;
  const Fixture f = make_fixture();
  auto pts = f.points(1);
  pts.resize(50);
  const std::int64_t week = 2300;
  const std::int64_t week_ns = week * 604'800'000'000'000;
  for (auto& g : pts) g.time_ns = week_ns + 200'000'000'000'000 + (g.time_ns % 1'000'000'000'000);
  write_las(d.path / "w.las", pts, 2, 1, utm_epsg_of(pts[0].position), false, week_ns);
  try {
    read_las(d.path / "w.las");
    FAIL() << "week time without the week";
  } catch (const ReplayError& e) {
    EXPECT_NE(std::string(e.what()).find("--gps-week"), std::string::npos) << e.what();
  }
  LasOptions o;
  o.gps_week = static_cast<int>(week);
  const LasFile las = read_las(d.path / "w.las", o);
  ASSERT_EQ(las.points.size(), 50u);
  for (std::size_t i = 0; i < 50; ++i) EXPECT_NEAR(static_cast<double>(las.points[i].time_ns - pts[i].time_ns), 0.0, 100.0);
}

TEST(Las, RefusesWhatItCannotReadWithTheReason) {
  TempDir d;
  const Fixture f = make_fixture();
  auto pts = f.points(1);
  pts.resize(100);
  const int epsg = utm_epsg_of(pts[0].position);
  const fs::path good = d.path / "g.las";
  write_las(good, pts, 2, 1, epsg, false);
  auto bytes = [&] {
    std::ifstream in(good, std::ios::binary);
    return std::vector<char>(std::istreambuf_iterator<char>(in), {});
  };
  auto expect_refused = [&](std::vector<char> b, const std::string& why) {
    const fs::path bad = d.path / "bad.las";
    std::ofstream(bad, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
    try {
      read_las(bad);
      ADD_FAILURE() << "accepted: " << why;
    } catch (const ReplayError& e) {
      EXPECT_NE(std::string(e.what()).find(why), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("bad.las"), std::string::npos) << e.what();
    }
  };
  auto b = bytes();
  b.resize(b.size() - 10);
  expect_refused(b, "cut short");
  b = bytes();
  b[0] = 'X';
  expect_refused(b, "no LASF signature");
  b = bytes();
  b[104] = 2;
  expect_refused(b, "point data format 2");
  b = bytes();
  b[104] = static_cast<char>(0x81);
  expect_refused(b, "LAZ");
  b = bytes();
  b[25] = 0;
  expect_refused(b, "LAS version 1.0");
  b = bytes();
  b.resize(100);
  expect_refused(b, "shorter than a LAS header");
  // An unsupported CRS is named.
  write_las(d.path / "bad.las", pts, 2, 1, epsg, false);
  LasOptions o;
  o.epsg = 2154;  // RGF93 / Lambert-93
  try {
    read_las(d.path / "bad.las", o);
    ADD_FAILURE() << "accepted EPSG 2154";
  } catch (const ReplayError& e) {
    EXPECT_NE(std::string(e.what()).find("EPSG:2154"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace calmon
