// calmon assess's outputs: one JSON object (the prediction per window, per parameter and per
// stretch), a table for the terminal, and an HTML page in the sortie report's style.
#pragma once

#include "calmon/assess.hpp"

#include <nlohmann/json.hpp>

#include <string>

namespace calmon {

struct AssessInfo {
  std::string trajectory_file;
  std::string sensor_model;
  double sea_hs_m = 0.0;
  std::optional<double> sea_direction_deg;  // unset: realizations spread over directions
  int realizations = 1;
  AssessOptions options;
  double block_s = 1.0;
  double window_s = 60.0;
  ParamVector tolerance = ParamVector::Zero();
};

nlohmann::json assess_json(const AssessResult& result, const AssessInfo& info);
std::string assess_table(const nlohmann::json& assessment);
std::string assess_html(const nlohmann::json& assessment);

}  // namespace calmon
