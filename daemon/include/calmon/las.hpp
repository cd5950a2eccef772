// LAS input (ASPRS LAS 1.2, 1.3 and 1.4; point formats 1, 3 and 6, which carry GPS time): a
// lidar engineer's georeferenced points, turned back into calmon's returns. The points were
// georeferenced by another tool with the installed calibration and the trajectory; each point's
// range and scan angle are recovered by inverse georeferencing with the same calibration and
// trajectory (estimator/assess.hpp, invert_georeference). Classes 9 (water) and 41 (water
// surface) set the surface flag.
//
// Strict: the signature, version, header and record sizes, point count and data offset must
// agree with the file's size; a format other than 1, 3 or 6, a compressed (LAZ) file or a
// coordinate reference system other than WGS84 geographic (EPSG 4326/4979) or WGS84 UTM (EPSG
// 326zz/327zz) is refused with the file and the reason. Heights are taken as ellipsoidal
// (`height_offset_m` is added to z first, e.g. the geoid height for an orthometric file).
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/replay.hpp"
#include "calmon/sensor_model.hpp"
#include "calmon/trajectory.hpp"

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace calmon {

struct LasPoint {
  std::int64_t time_ns = 0;   // sensor time base (GPS), from the file's GPS time
  double x = 0.0, y = 0.0, z = 0.0;  // scaled and offset (the CRS's units, metres or degrees)
  std::uint8_t classification = 0;
  std::uint8_t return_number = 1;
};

struct LasFile {
  int version_minor = 0;
  int point_format = 0;
  std::uint64_t points_declared = 0;
  bool adjusted_gps_time = false;  // global encoding bit 0: GPS seconds - 1e9 (else seconds of week)
  int epsg = 0;                    // from the GeoTIFF keys or the WKT (0: none found)
  std::vector<LasPoint> points;    // those selected
};

struct LasOptions {
  std::optional<int> gps_week;     // needed when the file holds GPS week time
  std::optional<int> epsg;         // overrides the file's CRS
  double height_offset_m = 0.0;
  TimeSelection select;
};

/// Reads the header, the CRS and the points; throws ReplayError naming the file and what is wrong.
LasFile read_las(const std::filesystem::path& file, const LasOptions& options = {});

struct LasConversion {
  std::vector<ReturnSample> returns;
  std::size_t outside_trajectory = 0;  // no INS pose at the point's time
  std::size_t not_inverted = 0;        // no range and angle reproduce the point (miss > max_miss_m)
  double max_miss_m_seen = 0.0;        // of those kept
};

/// Each point as the return that geolocates at it with `calibration` and the trajectory: range
/// and scan angle by inverse georeferencing (the best of 24 starting angles, then Gauss-Newton),
/// kept when it reproduces the point within max_miss_m.
LasConversion returns_from_las(const LasFile& las, const Trajectory& trajectory, const SensorModel& sensor,
                               const ParamVector& calibration, double max_miss_m = 0.05);

/// A point to write: its time, position and class.
struct LasWritePoint {
  std::int64_t time_ns = 0;
  GeodeticPoint position;
  std::uint8_t classification = 1;
};

/// Georeferences returns as a lidar's own software would: with `calibration` (the installed one)
/// and the trajectory; water-surface returns get class 9 (format 1, 3) or 41 (format 6).
std::vector<LasWritePoint> georeference_returns(const std::vector<ReturnSample>& returns, const Trajectory& trajectory,
                                                const SensorModel& sensor, const ParamVector& calibration,
                                                int point_format = 6);

/// Writes a LAS file per the ASPRS specification: version 1.minor (2-4), point format 1, 3 or 6,
/// coordinates in EPSG 4326/4979 (degrees, 1e-9) or WGS84 UTM 326zz/327zz (metres, 0.5 mm), heights
/// at 0.5 mm, GPS time adjusted standard (or seconds of week when week_ns is given), the CRS as
/// GeoTIFF keys or (wkt) an OGC WKT record. For calmon simulate --las and the tests.
void write_las(const std::filesystem::path& file, const std::vector<LasWritePoint>& points, int minor, int point_format,
               int epsg, bool wkt, std::optional<std::int64_t> week_ns = std::nullopt);

/// The WGS84 UTM EPSG code of the zone a point lies in.
int utm_epsg_of(const GeodeticPoint& p);

struct Config;
/// read_las, then returns_from_las with the configuration's sensor and installed calibration
/// ([parameters.*] reference values), for calmon calibrate and calmon-publish replay.
LasConversion las_returns(const std::filesystem::path& file, const Trajectory& trajectory, const Config& config,
                          const LasOptions& options);

}  // namespace calmon
