// The HTML report's parts: the SVG helpers (ticks, thinning, escaping) and the report drawn from
// hand-written logs (a sortie never closed, hostile text in a message, a parameter never judged).
// The report in a real browser is tests/report_browser.sh (from e2e_daemon).
#include "calmon/sortie_report.hpp"
#include "calmon/svg_plot.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>

namespace calmon {
namespace {

namespace fs = std::filesystem;

TEST(SvgPlot, NiceTicksAreOneTwoFiveStepsCoveringTheRange) {
  for (const auto& [lo, hi] : std::vector<std::pair<double, double>>{{0, 1}, {-0.013, 0.0121}, {3, 300}, {1e-6, 7e-6}}) {
    const auto t = svg::nice_ticks(lo, hi, 6);
    ASSERT_GE(t.size(), 3u) << lo << " " << hi;
    const double step = t[1] - t[0];
    const double mant = step / std::pow(10.0, std::floor(std::log10(step) + 1e-9));
    EXPECT_TRUE(std::abs(mant - 1) < 1e-9 || std::abs(mant - 2) < 1e-9 || std::abs(mant - 5) < 1e-9) << step;
    EXPECT_GE(t.front(), lo - 1e-12);
    EXPECT_LE(t.back(), hi + 1e-12);
    EXPECT_LT(t.front() - step, lo);  // no tick left out at either end
    EXPECT_GT(t.back() + step, hi);
  }
  EXPECT_TRUE(svg::nice_ticks(1, 1).empty());
  EXPECT_TRUE(svg::nice_ticks(0, std::numeric_limits<double>::infinity()).empty());
}

TEST(SvgPlot, ThinnedLineKeepsTheEnvelopeAndTheGaps) {
  std::mt19937 rng(7);
  std::normal_distribution<double> n(0.0, 1.0);
  std::vector<double> x, y;
  for (int i = 0; i < 20000; ++i) {
    x.push_back(i * 0.5);
    y.push_back(i >= 9000 && i < 9500 ? std::numeric_limits<double>::quiet_NaN() : n(rng));
  }
  y[1234] = 9.0;  // one spike must survive thinning
  std::vector<double> ox, oy;
  svg::thin_line(x, y, x.front(), x.back(), 500, ox, oy);
  EXPECT_LE(ox.size(), 4u * 501u + 2u);
  double mx = -1e9, mn = 1e9;
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (std::isfinite(y[i])) mx = std::max(mx, y[i]), mn = std::min(mn, y[i]);
  }
  double omx = -1e9, omn = 1e9;
  bool gap = false;
  for (std::size_t i = 0; i < oy.size(); ++i) {
    if (!std::isfinite(oy[i])) {
      gap = gap || (ox[i] >= 4500 && ox[i] < 4750);
      continue;
    }
    omx = std::max(omx, oy[i]), omn = std::min(omn, oy[i]);
    if (i > 0) {
      EXPECT_GE(ox[i], ox[i - 1]);  // still in time order
    }
  }
  EXPECT_EQ(omx, mx);  // exact: thinning picks samples, it does not average
  EXPECT_EQ(omn, mn);
  EXPECT_TRUE(gap) << "the NaN stretch must stay a gap";
  svg::Band b;
  std::vector<double> lo(y.size()), hi(y.size());
  for (std::size_t i = 0; i < y.size(); ++i) lo[i] = y[i] - 1, hi[i] = y[i] + 1;
  svg::thin_band(x, lo, hi, x.front(), x.back(), 500, b);
  double bmax = -1e9;
  for (double v : b.hi) {
    if (std::isfinite(v)) bmax = std::max(bmax, v);
  }
  EXPECT_EQ(bmax, 10.0);  // the spike's upper bound
  EXPECT_LT(b.x.size(), 2u * 501u + 4u);
}

TEST(SvgPlot, EscapesText) {
  EXPECT_EQ(svg::escape("a<b & \"c\" 'd'>"), "a&lt;b &amp; &quot;c&quot; &#39;d&#39;&gt;");
  svg::Plot p("t<", "x", "y");
  p.add(svg::Line{{0, 1, 2}, {0, 1, 0}, "est", "<script>"});
  const std::string s = p.render("id");
  EXPECT_EQ(s.find("<script>"), std::string::npos);
  EXPECT_NE(s.find("&lt;script&gt;"), std::string::npos);
  EXPECT_NE(s.find("<path class=\"est\""), std::string::npos);
}

struct TempDir {
  fs::path path = fs::temp_directory_path() / ("calmon_test_report_" + std::to_string(::getpid()));
  TempDir() { fs::create_directories(path / "lidar0" / "s1"); }
  ~TempDir() { fs::remove_all(path); }
};

nlohmann::json health_line(double t, double roll, const std::string& roll_state) {
  return {{"time_s", t},
          {"valid", true},
          {"tpu_vertical_m", 0.05},
          {"tpu_horizontal_m", 0.2},
          {"position", {{"latitude_deg", 43.0 + t * 1e-5}, {"longitude_deg", 5.0}, {"height_m", 400.0}}},
          {"sortie_blocks", {{"used", t - 1000}, {"excluded_by_reason", {{"rough_surface", 0}}}}},
          {"parameters",
           {{"boresight_roll", {{"value", roll}, {"sigma", 0.002}, {"reference", 0.0}, {"tolerance", 0.005},
                                {"state", roll_state}, {"unit", "deg"}}},
            {"boresight_yaw", {{"value", -3.0}, {"sigma", 0.6}, {"reference", 0.0}, {"tolerance", 0.05},
                               {"state", "unobservable"}, {"unit", "deg"}}}}}};
}

TEST(SortieReport, DrawnFromLogsOfASortieNeverClosed) {
  TempDir d;
  const fs::path dir = d.path / "lidar0" / "s1";
  {
    std::ofstream h(dir / "health.jsonl");
    for (int i = 0; i < 120; ++i) {
      const double roll = i < 60 ? 0.0 : 0.03;
      h << health_line(1000.0 + i, roll, i < 20 ? "unobservable" : i < 70 ? "nominal" : "drift").dump() << '\n';
    }
    h << "{\"time_s\": 11";  // a cut last line
    std::ofstream a(dir / "alerts.jsonl");
    a << nlohmann::json{{"time_s", 1070.0}, {"parameter", "boresight_roll"}, {"level", "drift"},
                        {"message", "boresight_roll DRIFT <script>alert(1)</script> & more"}}
             .dump()
      << '\n';
  }
  SortieReportSummary s;
  const std::string html = sortie_report_html(dir, &s);
  EXPECT_FALSE(s.closed);
  EXPECT_EQ(s.estimates, 120u);
  EXPECT_EQ(s.parameters, 2u);
  EXPECT_EQ(s.alerts, 1u);
  EXPECT_EQ(s.unreadable_lines, 1u);
  EXPECT_NE(html.find("No summary.json: the sortie was not closed"), std::string::npos);
  EXPECT_EQ(html.find("<script>"), std::string::npos) << "a message is text, never markup";
  EXPECT_NE(html.find("DRIFT &lt;script&gt;"), std::string::npos);
  EXPECT_NE(html.find("id=\"param-0\""), std::string::npos);
  EXPECT_NE(html.find("class=\"mk-drift\""), std::string::npos);
  EXPECT_NE(html.find("not judged during the sortie"), std::string::npos) << "yaw was never judged";
  EXPECT_NE(html.find("class=\"st-drift\""), std::string::npos);
  EXPECT_NE(html.find("<td class=\"lvl-drift\">drift</td>"), std::string::npos);
  // Judged 100 of 120 lines.
  EXPECT_NE(html.find(">83 %<"), std::string::npos);
  // Deterministic: the same logs, the same bytes.
  EXPECT_EQ(html, sortie_report_html(dir));
  const SortieReportSummary w = write_sortie_report(dir, dir / "report.html");
  EXPECT_EQ(w.estimates, 120u);
  EXPECT_FALSE(fs::exists(dir / "report.html.tmp"));
  EXPECT_EQ(fs::file_size(dir / "report.html"), html.size());
  EXPECT_THROW(sortie_report_html(d.path / "nothing"), std::runtime_error);
}

}  // namespace
}  // namespace calmon
