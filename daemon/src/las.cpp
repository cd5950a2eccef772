#include "calmon/las.hpp"

#include "calmon/assess.hpp"
#include "calmon/config.hpp"
#include "calmon/geodesy.hpp"
#include "calmon/rotation.hpp"

#include <GeographicLib/UTMUPS.hpp>

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <numbers>
#include <regex>

namespace calmon {
namespace {

namespace fs = std::filesystem;

template <class T>
T get(const unsigned char* p) {
  T v;
  std::memcpy(&v, p, sizeof v);  // LAS is little-endian, as is every machine calmon runs on
  return v;
}

[[noreturn]] void fail(const fs::path& f, const std::string& why) { throw ReplayError(f.string() + ": " + why); }

// GPS time of a point to the sensor time base, exactly: whole seconds and the fraction apart.
std::int64_t to_ns(double t, bool adjusted, std::int64_t week_ns) {
  const double whole = std::floor(t);
  const auto frac_ns = static_cast<std::int64_t>(std::llround((t - whole) * 1e9));
  const auto s = static_cast<std::int64_t>(whole);
  return s * 1'000'000'000 + frac_ns + (adjusted ? 1'000'000'000'000'000'000 : week_ns);
}

// The EPSG code of a WKT: the last AUTHORITY["EPSG","n"] (WKT1) or ID["EPSG",n] (WKT2), which
// is the outermost (projected) CRS's.
// A code too long for an int names no EPSG CRS: an error, never an exception of another kind
// (found by fuzz/fuzz_las.cpp: std::stoi threw out_of_range).
int epsg_of_wkt(const std::string& wkt, const fs::path& file) {
  static const std::regex re(R"re((AUTHORITY|ID)\[\s*"EPSG"\s*,\s*"?(\d+)"?\s*\])re", std::regex::icase);
  int code = 0;
  for (auto it = std::sregex_iterator(wkt.begin(), wkt.end(), re); it != std::sregex_iterator(); ++it) {
    const std::string digits = (*it)[2].str();
    const auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), code);
    if (ec != std::errc() || end != digits.data() + digits.size()) {
      fail(file, "its WKT names EPSG code " + digits.substr(0, 24) + ", beyond any EPSG code");
    }
  }
  return code;
}

}  // namespace

LasFile read_las(const fs::path& file, const LasOptions& opt) {
  std::ifstream in(file, std::ios::binary);
  if (!in) fail(file, "cannot open");
  const auto size = static_cast<std::uint64_t>(fs::file_size(file));
  unsigned char h[375] = {};
  in.read(reinterpret_cast<char*>(h), 227);
  if (in.gcount() < 227) fail(file, "shorter than a LAS header (227 bytes)");
  if (std::memcmp(h, "LASF", 4) != 0) fail(file, "not a LAS file (no LASF signature)");
  LasFile out;
  const int major = h[24], minor = h[25];
  out.version_minor = minor;
  if (major != 1 || minor < 2 || minor > 4) {
    fail(file, "LAS version " + std::to_string(major) + "." + std::to_string(minor) + " (calmon reads 1.2 to 1.4)");
  }
  const auto header_size = get<std::uint16_t>(h + 94);
  const auto data_offset = get<std::uint32_t>(h + 96);
  const auto n_vlr = get<std::uint32_t>(h + 100);
  const int format_byte = h[104];
  const auto record_len = get<std::uint16_t>(h + 105);
  const std::uint16_t encoding = get<std::uint16_t>(h + 6);
  const std::size_t min_header = minor == 2 ? 227 : minor == 3 ? 235 : 375;
  if (header_size < min_header || header_size > data_offset) {
    fail(file, "header size " + std::to_string(header_size) + " (LAS 1." + std::to_string(minor) + " needs " +
                   std::to_string(min_header) + ", and at most the point data offset " + std::to_string(data_offset) + ")");
  }
  if (minor == 4) {
    in.read(reinterpret_cast<char*>(h + 227), 375 - 227);
    if (in.gcount() < 375 - 227) fail(file, "LAS 1.4 header cut short");
  }
  if (format_byte & 0xC0) fail(file, "compressed point data (LAZ): decompress it first (laszip)");
  out.point_format = format_byte;
  std::size_t base = 0;
  switch (out.point_format) {
    case 1: base = 28; break;
    case 3: base = 34; break;
    case 6: base = 30; break;
    default:
      fail(file, "point data format " + std::to_string(out.point_format) +
                     " (calmon reads 1, 3 and 6: the formats with GPS time and no waveforms)");
  }
  if (record_len < base) {
    fail(file, "point record length " + std::to_string(record_len) + " is below format " +
                   std::to_string(out.point_format) + "'s " + std::to_string(base) + " bytes");
  }
  out.points_declared = get<std::uint32_t>(h + 107);
  if (minor == 4) {
    const auto n64 = get<std::uint64_t>(h + 247);
    if (out.points_declared != 0 && out.points_declared != n64) {
      fail(file, "legacy point count " + std::to_string(out.points_declared) + " disagrees with the 1.4 count " +
                     std::to_string(n64));
    }
    out.points_declared = n64;
  }
  if (data_offset > size || (size - data_offset) / record_len < out.points_declared) {
    fail(file, "declares " + std::to_string(out.points_declared) + " points of " + std::to_string(record_len) +
                   " bytes from offset " + std::to_string(data_offset) + ", but the file has " + std::to_string(size) +
                   " bytes (cut short?)");
  }
  out.adjusted_gps_time = (encoding & 1u) != 0;
  const double sx = get<double>(h + 131), sy = get<double>(h + 139), sz = get<double>(h + 147);
  const double ox = get<double>(h + 155), oy = get<double>(h + 163), oz = get<double>(h + 171);
  for (double v : {sx, sy, sz}) {
    if (!(std::isfinite(v) && v != 0.0)) fail(file, "a coordinate scale factor is zero or not finite");
  }
  for (double v : {ox, oy, oz}) {
    if (!std::isfinite(v)) fail(file, "a coordinate offset is not finite");
  }

  // Variable length records: the CRS (GeoTIFF keys, or OGC WKT).
  std::uint64_t pos = header_size;
  int geokey_epsg = 0, wkt_epsg = 0;
  for (std::uint32_t v = 0; v < n_vlr; ++v) {
    if (pos + 54 > data_offset) fail(file, "variable length record " + std::to_string(v) + " runs into the point data");
    unsigned char vh[54];
    in.seekg(static_cast<std::streamoff>(pos));
    in.read(reinterpret_cast<char*>(vh), 54);
    const std::string user(reinterpret_cast<const char*>(vh + 2), strnlen(reinterpret_cast<const char*>(vh + 2), 16));
    const auto record_id = get<std::uint16_t>(vh + 18);
    const auto length = get<std::uint16_t>(vh + 20);
    if (pos + 54 + length > data_offset) fail(file, "variable length record " + std::to_string(v) + " runs into the point data");
    std::vector<unsigned char> body(length);
    in.read(reinterpret_cast<char*>(body.data()), length);
    if (user == "LASF_Projection" && record_id == 34735 && length >= 8) {
      const auto keys = get<std::uint16_t>(body.data() + 6);
      for (std::size_t k = 0; k < keys && 8 + 8 * (k + 1) <= length; ++k) {
        const unsigned char* e = body.data() + 8 + 8 * k;
        const auto id = get<std::uint16_t>(e), loc = get<std::uint16_t>(e + 2), value = get<std::uint16_t>(e + 6);
        if (loc != 0) continue;
        if (id == 3072 && value != 0 && value != 32767) geokey_epsg = value;         // ProjectedCSTypeGeoKey
        if (id == 2048 && value != 0 && value != 32767 && geokey_epsg == 0) geokey_epsg = value;  // GeographicTypeGeoKey
      }
    } else if (user == "LASF_Projection" && record_id == 2112) {
      wkt_epsg = epsg_of_wkt(std::string(body.begin(), body.end()), file);
    }
    pos += 54 + length;
  }
  out.epsg = opt.epsg ? *opt.epsg : (wkt_epsg != 0 ? wkt_epsg : geokey_epsg);

  std::int64_t week_ns = 0;
  if (!out.adjusted_gps_time) {
    if (!opt.gps_week) {
      fail(file, "holds GPS week time (global encoding bit 0 clear): give the GPS week (--gps-week)");
    }
    week_ns = static_cast<std::int64_t>(*opt.gps_week) * 604'800'000'000'000;
  }

  // The points, in chunks.
  const std::size_t t_at = out.point_format == 6 ? 22 : 20;
  const std::size_t class_at = out.point_format == 6 ? 16 : 15;
  in.seekg(static_cast<std::streamoff>(data_offset));
  const std::size_t per_chunk = std::max<std::size_t>(1, 65536 / record_len);
  std::vector<unsigned char> buf(per_chunk * record_len);
  std::uint64_t done = 0, kept_candidates = 0;
  while (done < out.points_declared) {
    const auto n = static_cast<std::size_t>(std::min<std::uint64_t>(per_chunk, out.points_declared - done));
    in.read(reinterpret_cast<char*>(buf.data()), static_cast<std::streamsize>(n * record_len));
    if (static_cast<std::size_t>(in.gcount()) != n * record_len) fail(file, "point data cut short");
    for (std::size_t i = 0; i < n; ++i) {
      const unsigned char* p = buf.data() + i * record_len;
      const double t = get<double>(p + t_at);
      // Within calmon's time range (kMaxAbsTimeNs, 4e18 ns) once the base is added, so that no
      // sum overflows.
      const double base_s = out.adjusted_gps_time ? 1e9 : static_cast<double>(week_ns) * 1e-9;
      if (!std::isfinite(t) || std::abs(t) > 4e9 || std::abs(t + base_s) > 3.9e9) {
        fail(file, "point " + std::to_string(done + i) + ": GPS time " + std::to_string(t) + " is not a time");
      }
      LasPoint q;
      q.time_ns = to_ns(t, out.adjusted_gps_time, week_ns);
      if (!opt.select.contains(q.time_ns)) continue;
      if (kept_candidates++ % opt.select.keep_every != 0) continue;
      q.x = get<std::int32_t>(p) * sx + ox;
      q.y = get<std::int32_t>(p + 4) * sy + oy;
      q.z = get<std::int32_t>(p + 8) * sz + oz + opt.height_offset_m;
      q.classification = out.point_format == 6 ? p[class_at] : static_cast<std::uint8_t>(p[class_at] & 0x1F);
      q.return_number = out.point_format == 6 ? static_cast<std::uint8_t>(p[14] & 0x0F) : static_cast<std::uint8_t>(p[14] & 0x07);
      out.points.push_back(q);
    }
    done += n;
    if (opt.select.on_rows && (done / per_chunk) % 16 == 0) opt.select.on_rows(done);
  }
  if (!out.points.empty() && out.epsg == 0) {
    fail(file, "names no coordinate reference system (no GeoTIFF keys, no WKT): give its EPSG code (--las-epsg)");
  }
  const bool geographic = out.epsg == 4326 || out.epsg == 4979;
  const bool utm = (out.epsg > 32600 && out.epsg <= 32660) || (out.epsg > 32700 && out.epsg <= 32760);
  if (!out.points.empty() && !geographic && !utm) {
    fail(file, "coordinate reference system EPSG:" + std::to_string(out.epsg) +
                   " (calmon converts WGS84 geographic, EPSG 4326/4979, and WGS84 UTM, EPSG 32601-32660/32701-32760)");
  }
  return out;
}

LasConversion returns_from_las(const LasFile& las, const Trajectory& traj, const SensorModel& sensor,
                               const ParamVector& x, double max_miss_m) {
  LasConversion out;
  out.returns.reserve(las.points.size());
  const Geolocator geo(sensor, x);
  const double latency_s = x[index(Param::time_latency)];
  const auto latency_ns = static_cast<std::int64_t>(std::llround(latency_s * 1e9));
  const bool utm = las.epsg > 32600;
  const int zone = las.epsg > 32700 ? las.epsg - 32700 : las.epsg - 32600;
  const bool north = las.epsg < 32700;
  constexpr double kRad = std::numbers::pi / 180.0;
  InterpolatedPose pose;
  for (const LasPoint& p : las.points) {
    if (traj.pose_at(p.time_ns + latency_ns, pose, false) != PoseStatus::ok) {
      ++out.outside_trajectory;
      continue;
    }
    GeodeticPoint g;
    if (utm) {
      double lat = 0.0, lon = 0.0;
      GeographicLib::UTMUPS::Reverse(zone, north, p.x, p.y, lat, lon);
      g = {lat * kRad, lon * kRad, p.z};
    } else {
      g = {p.y * kRad, p.x * kRad, p.z};
    }
    // The starting angle: the best of 24 around the scan (Gauss-Newton then converges on the
    // right side of the cone or fan).
    const Eigen::Vector3d want = R_e_n(pose.position.latitude_rad, pose.position.longitude_rad).transpose() *
                                 (to_ecef(g) - to_ecef(pose.position));
    ReturnSample probe;
    probe.range_m = want.norm();
    double best = std::numeric_limits<double>::infinity(), guess = 0.0;
    for (int k = 0; k < 24; ++k) {
      probe.scan_angle_rad = wrap_pi(-std::numbers::pi + (k + 0.5) * std::numbers::pi / 12.0);
      const Observation obs = make_observation(probe, pose, latency_s, 0.0, 0.0, 0);
      const double miss = (geo.offset(obs) - want).norm();
      if (miss < best) best = miss, guess = probe.scan_angle_rad;
    }
    const auto inv = invert_georeference(geo, pose, g, guess, latency_s);
    if (!inv || !(inv->miss_m <= max_miss_m)) {
      ++out.not_inverted;
      continue;
    }
    out.max_miss_m_seen = std::max(out.max_miss_m_seen, inv->miss_m);
    ReturnSample r;
    r.time_ns = p.time_ns;
    r.range_m = inv->range_m;
    r.scan_angle_rad = inv->scan_angle_rad;
    r.flags = (p.classification == 9 || p.classification == 41) ? kFlagWaterSurface : 0u;
    out.returns.push_back(r);
  }
  return out;
}

LasConversion las_returns(const fs::path& file, const Trajectory& trajectory, const Config& config,
                          const LasOptions& options) {
  const LasFile las = read_las(file, options);
  const auto sensor = make_sensor(config);
  LasConversion c = returns_from_las(las, trajectory, *sensor, config.reference);
  if (c.returns.empty() && !las.points.empty()) {
    throw ReplayError(file.string() + ": none of its " + std::to_string(las.points.size()) +
                      " points is a return of this trajectory with the installed calibration (" +
                      std::to_string(c.outside_trajectory) + " outside the trajectory, " + std::to_string(c.not_inverted) +
                      " not reproduced within 5 cm): check the trajectory, the GPS week, the CRS and [parameters]");
  }
  return c;
}

namespace {
template <class T>
void put(std::vector<unsigned char>& b, std::size_t at, T v) {
  if (b.size() < at + sizeof v) b.resize(at + sizeof v);
  std::memcpy(b.data() + at, &v, sizeof v);
}
}  // namespace

int utm_epsg_of(const GeodeticPoint& p) {
  constexpr double kDeg = 180.0 / std::numbers::pi;
  const int zone = GeographicLib::UTMUPS::StandardZone(p.latitude_rad * kDeg, p.longitude_rad * kDeg);
  return (p.latitude_rad >= 0 ? 32600 : 32700) + zone;
}

std::vector<LasWritePoint> georeference_returns(const std::vector<ReturnSample>& returns, const Trajectory& traj,
                                                const SensorModel& sensor, const ParamVector& x, int point_format) {
  std::vector<LasWritePoint> out;
  out.reserve(returns.size());
  const Geolocator g(sensor, x);
  const double latency = x[index(Param::time_latency)];
  const auto latency_ns = static_cast<std::int64_t>(std::llround(latency * 1e9));
  InterpolatedPose pose;
  for (const ReturnSample& r : returns) {
    if (traj.pose_at(r.time_ns + latency_ns, pose, false) != PoseStatus::ok) continue;
    const Observation obs = make_observation(r, pose, latency, 0.0, 0.0, 0);
    const Eigen::Vector3d p_e =
        to_ecef(pose.position) + R_e_n(pose.position.latitude_rad, pose.position.longitude_rad) * g.offset(obs);
    const bool surface = (r.flags & kFlagWaterSurface) != 0;
    out.push_back({r.time_ns, from_ecef(p_e), static_cast<std::uint8_t>(surface ? (point_format == 6 ? 41 : 9) : 1)});
  }
  return out;
}

void write_las(const fs::path& f, const std::vector<LasWritePoint>& pts, int minor, int format, int epsg, bool wkt,
               std::optional<std::int64_t> week_ns) {
  constexpr double kDeg = 180.0 / std::numbers::pi;
  const bool geographic = epsg == 4326 || epsg == 4979;
  const bool north = epsg < 32700;
  const int zone = epsg > 32700 ? epsg - 32700 : epsg - 32600;
  const std::size_t header = minor == 2 ? 227 : minor == 3 ? 235 : 375;
  const std::uint16_t rec = format == 1 ? 28 : format == 3 ? 34 : 30;
  std::vector<unsigned char> vlr(54, 0);
  std::memcpy(vlr.data() + 2, "LASF_Projection", 15);
  if (wkt) {
    const std::string text =
        geographic ? "GEOGCS[\"WGS 84\",DATUM[\"WGS_1984\",SPHEROID[\"WGS 84\",6378137,298.257223563]],AUTHORITY[\"EPSG\",\"" +
                         std::to_string(epsg) + "\"]]"
                   : "PROJCS[\"WGS 84 / UTM zone " + std::to_string(zone) + (north ? "N" : "S") +
                         "\",GEOGCS[\"WGS 84\",AUTHORITY[\"EPSG\",\"4326\"]],PROJECTION[\"Transverse_Mercator\"],"
                         "UNIT[\"metre\",1],AUTHORITY[\"EPSG\",\"" +
                         std::to_string(epsg) + "\"]]";
    put<std::uint16_t>(vlr, 18, 2112);
    put<std::uint16_t>(vlr, 20, static_cast<std::uint16_t>(text.size() + 1));
    vlr.insert(vlr.end(), text.begin(), text.end());
    vlr.push_back(0);
  } else {
    // GeoKeyDirectory: version 1.1.0, two keys: GTModelType (1 projected, 2 geographic) and
    // ProjectedCSType (3072) or GeographicType (2048).
    const std::vector<std::uint16_t> keys = {1, 1, 0, 2, 1024, 0, 1, std::uint16_t(geographic ? 2 : 1),
                                             std::uint16_t(geographic ? 2048 : 3072), 0, 1, std::uint16_t(epsg)};
    put<std::uint16_t>(vlr, 18, 34735);
    put<std::uint16_t>(vlr, 20, static_cast<std::uint16_t>(keys.size() * 2));
    for (auto k : keys) put<std::uint16_t>(vlr, vlr.size(), k);
  }
  std::vector<std::array<double, 3>> xyz;
  xyz.reserve(pts.size());
  for (const auto& p : pts) {
    double x = p.position.longitude_rad * kDeg, y = p.position.latitude_rad * kDeg;
    if (!geographic) {
      int z = 0;
      bool n = true;
      GeographicLib::UTMUPS::Forward(p.position.latitude_rad * kDeg, p.position.longitude_rad * kDeg, z, n, x, y, zone);
    }
    xyz.push_back({x, y, p.position.height_m});
  }
  const double s = geographic ? 1e-9 : 0.0005, sz = 0.0005;
  const double ox = xyz.empty() ? 0.0 : std::round(xyz[0][0]), oy = xyz.empty() ? 0.0 : std::round(xyz[0][1]);
  std::vector<unsigned char> h(header, 0);
  std::memcpy(h.data(), "LASF", 4);
  put<std::uint16_t>(h, 6, static_cast<std::uint16_t>((week_ns ? 0 : 1) | (wkt ? 16 : 0)));
  h[24] = 1;
  h[25] = static_cast<unsigned char>(minor);
  std::memcpy(h.data() + 26, "calmon simulate", 15);
  std::memcpy(h.data() + 58, "calmon", 6);
  put<std::uint16_t>(h, 94, static_cast<std::uint16_t>(header));
  put<std::uint32_t>(h, 96, static_cast<std::uint32_t>(header + vlr.size()));
  put<std::uint32_t>(h, 100, 1);
  h[104] = static_cast<unsigned char>(format);
  put<std::uint16_t>(h, 105, rec);
  put<std::uint32_t>(h, 107, format == 6 || pts.size() > 0xffffffffu ? 0u : static_cast<std::uint32_t>(pts.size()));
  put<double>(h, 131, s);
  put<double>(h, 139, s);
  put<double>(h, 147, sz);
  put<double>(h, 155, ox);
  put<double>(h, 163, oy);
  put<double>(h, 171, 0.0);
  if (!xyz.empty()) {
    double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
    for (const auto& v : xyz) {
      for (int k = 0; k < 3; ++k) lo[k] = std::min(lo[k], v[static_cast<std::size_t>(k)]), hi[k] = std::max(hi[k], v[static_cast<std::size_t>(k)]);
    }
    for (int k = 0; k < 3; ++k) {
      put<double>(h, 179 + 16 * static_cast<std::size_t>(k), hi[k]);
      put<double>(h, 187 + 16 * static_cast<std::size_t>(k), lo[k]);
    }
  }
  if (minor == 4) put<std::uint64_t>(h, 247, pts.size());
  const fs::path tmp = f.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(h.data()), static_cast<std::streamsize>(h.size()));
    out.write(reinterpret_cast<const char*>(vlr.data()), static_cast<std::streamsize>(vlr.size()));
    std::vector<unsigned char> r(rec, 0);
    for (std::size_t i = 0; i < pts.size(); ++i) {
      std::fill(r.begin(), r.end(), 0);
      put<std::int32_t>(r, 0, static_cast<std::int32_t>(std::llround((xyz[i][0] - ox) / s)));
      put<std::int32_t>(r, 4, static_cast<std::int32_t>(std::llround((xyz[i][1] - oy) / s)));
      put<std::int32_t>(r, 8, static_cast<std::int32_t>(std::llround(xyz[i][2] / sz)));
      // Seconds from the time base's whole seconds, so the double keeps what it can.
      const std::int64_t base = week_ns ? *week_ns : 1'000'000'000'000'000'000;
      const std::int64_t d = pts[i].time_ns - base;
      const double t = static_cast<double>(d / 1'000'000'000) + static_cast<double>(d % 1'000'000'000) * 1e-9;
      if (format == 6) {
        r[14] = 0x11;  // return 1 of 1
        r[16] = pts[i].classification;
        put<double>(r, 22, t);
      } else {
        r[14] = 0x09;
        r[15] = static_cast<unsigned char>(pts[i].classification & 0x1F);
        put<double>(r, 20, t);
      }
      out.write(reinterpret_cast<const char*>(r.data()), rec);
    }
    out.flush();
    if (!out) throw ReplayError(tmp.string() + ": write failed");
  }
  fs::rename(tmp, f);
}

}  // namespace calmon
