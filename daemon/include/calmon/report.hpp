// Calibration results for people and programs: a readable table and one JSON object.
// Angles in degrees, lengths in metres, times in seconds; an infinite sigma is JSON null.
#pragma once

#include "calmon/adjustment.hpp"

#include <nlohmann/json.hpp>

#include <string>

namespace calmon {

nlohmann::json to_json(const AdjustmentResult& result, const PreparationCounts& data);
std::string format_table(const AdjustmentResult& result, const PreparationCounts& data,
                         const ParamVector& reference);

}  // namespace calmon
