// The sortie report a hydrographer opens: one self-contained HTML file (inline SVG and CSS, no
// script, nothing fetched), read from a sortie's log directory (summary.json, health.jsonl,
// alerts.jsonl). Per monitored parameter, the estimate over sortie time with its +-1 sigma and
// +-k_drift sigma bands against the installed value and its tolerance, the stretches in which it
// was not judged, and the alerts with their messages; the blocks used and excluded by reason; the
// total propagated uncertainty; the flight track coloured by state; the summary table and the
// alert list. A sortie without summary.json (still running, or cut) is reported from its logs and
// says so.
#pragma once

#include "calmon/track.hpp"

#include <cstddef>
#include <filesystem>
#include <string>

namespace calmon {

/// A parameter's history across sorties, for the report's "Across sorties" section (read from
/// the history database by history::report_history; plain data here, so that the report needs no
/// database).
struct HistoryView {
  struct Sortie {
    std::string sortie_id;
    double mid_time_s = 0, value = 0, sigma = 0;
    bool this_sortie = false;
  };
  struct Parameter {
    std::string name, unit;
    std::vector<Sortie> sorties;      // with an estimate, oldest first
    double reference = 0, tolerance = 0;
    bool has_trend = false;
    double trend_t0_s = 0, trend_intercept = 0, trend_slope_per_day = 0, trend_sigma_slope_per_day = 0;
    double trend_statistic = 0, trend_critical = 0;
    bool creep = false;
  };
  std::string store;                  // the database's name
  std::string problem;                // why there is no history ("" when there is)
  std::vector<Parameter> parameters;
};

struct SortieReportSummary {
  std::size_t estimates = 0;       // health lines drawn
  std::size_t parameters = 0;      // parameter plots
  std::size_t alerts = 0;          // warning, drift and blind alerts
  std::size_t unreadable_lines = 0;
  bool closed = false;             // summary.json was there
};

/// The report as HTML; throws std::runtime_error when health.jsonl is missing.
std::string sortie_report_html(const std::filesystem::path& sortie_dir, SortieReportSummary* summary = nullptr);
/// The same from logs already read (read_sortie_logs); sortie_dir gives summary.json and the names.
std::string sortie_report_html(const std::filesystem::path& sortie_dir, const SortieLogs& logs,
                               SortieReportSummary* summary = nullptr, const HistoryView* history = nullptr);

/// Writes sortie_report_html() to file atomically (a temporary file renamed).
SortieReportSummary write_sortie_report(const std::filesystem::path& sortie_dir, const std::filesystem::path& file);
SortieReportSummary write_sortie_report(const std::filesystem::path& sortie_dir, const SortieLogs& logs,
                                        const std::filesystem::path& file, const HistoryView* history = nullptr);

/// The page's style sheet and frame, shared with calmon assess's report.
std::string html_page_head(const std::string& title);
std::string html_page_tail();
/// Seconds as h:mm:ss (the reports' sortie time).
std::string clock_text(double seconds);

}  // namespace calmon
