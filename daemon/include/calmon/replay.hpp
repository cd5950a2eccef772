// Replay files of ../shared/CONVENTIONS.md: ins.csv, returns.csv (columns found by header name,
// extra columns allowed, any order), Applanix SBET, and calmon's own truth.csv from the simulator.
//
// Times: `time_s` is decimal seconds of the sensor time base, converted exactly to int64
// nanoseconds (a double cannot hold GPS seconds to the nanosecond). Errors throw ReplayError
// naming the file, the line and the column.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/sound_speed.hpp"
#include "calmon/trajectory.hpp"

#include <cstdint>
#include <filesystem>
#include <limits>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <optional>
#include <stdexcept>
#include <string_view>
#include <vector>

namespace calmon {

class ReplayError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Decimal seconds ("1400000000.123456789", "-0.5", "1.4e9") to nanoseconds; nullopt if malformed.
std::optional<std::int64_t> parse_time_ns(std::string_view text);
/// Nanoseconds to decimal seconds with nine decimals.
std::string format_time_s(std::int64_t time_ns);

struct InsDefaults {
  Eigen::Vector3d sigma_attitude_rad = Eigen::Vector3d::Zero();  // used where the file has no sigma columns
  Eigen::Vector3d sigma_position_m = Eigen::Vector3d::Zero();
};

/// What of a replay file to keep: a time window (inclusive, sensor time) and, for returns and
/// pings, every keep_every-th of those inside it (decimation; pings whole). Rows outside are
/// still read and checked (a bad row anywhere is an error), but not kept, so memory follows the
/// selection, not the file.
struct TimeSelection {
  std::int64_t from_ns = std::numeric_limits<std::int64_t>::min();
  std::int64_t to_ns = std::numeric_limits<std::int64_t>::max();
  std::uint32_t keep_every = 1;
  // Called every 65,536 rows read (kept or not) with the rows read so far: progress.
  std::function<void(std::uint64_t rows)> on_rows;
  bool contains(std::int64_t t) const { return t >= from_ns && t <= to_ns; }
  /// The same window widened by margin_ns each side (the INS around the returns), no decimation.
  TimeSelection widened(std::int64_t margin_ns) const;
};

std::vector<InsSample> read_ins_csv(const std::filesystem::path& file, const InsDefaults& defaults,
                                    const TimeSelection& select = {});
std::vector<ReturnSample> read_returns_csv(const std::filesystem::path& file, const TimeSelection& select = {});
/// pings.csv (multibeam), one row per beam: time_s, ping, beam_angle_deg, range_m (one-way,
/// uniform sound speed) or twtt_s (two-way travel time, to be refracted: sound_speed.hpp), flags
/// (bit 0: a seafloor detection); each beam becomes one ReturnSample with the beam angle as its
/// scan angle. All beams of one ping must share its time_s. With twtt_s (and no range_m), the
/// samples' range_m is 0 and twtt_s holds the times.
struct PingsFile {
  std::vector<ReturnSample> beams;
  std::vector<double> twtt_s;  // empty when the file gives ranges
};
PingsFile read_pings_csv(const std::filesystem::path& file, const TimeSelection& select = {});
/// svp.csv: depth_m (below the water surface, increasing), sound_speed_mps.
SoundSpeedProfile read_svp_csv(const std::filesystem::path& file);
void write_svp_csv(const std::filesystem::path& file, const SoundSpeedProfile& svp);
/// A CARIS SVP file (`[SVP_VERSION_1]` or `[SVP_VERSION_2]`, then the file's name, then per cast
/// a `Section` line followed by "depth speed" lines: depth in metres below the surface, speed in
/// m/s). A run refracts through one profile: `cast` (1-based) picks one of several; 0 takes the
/// file's only cast and refuses a file of several, listing their Section lines. Errors name the
/// file and the line.
SoundSpeedProfile read_caris_svp(const std::filesystem::path& file, int cast = 0);
/// svp.csv, or a CARIS SVP file when its first line says so (cast: as read_caris_svp; an svp.csv
/// is one profile, cast 0 or 1).
SoundSpeedProfile read_svp(const std::filesystem::path& file, int cast = 0);
/// Every cast of a CARIS SVP file, each at the time of its Section line ("Section YYYY-DDD
/// HH:MM:SS", UTC, turned into GPS time), for the pings to take theirs by time (selection); an
/// svp.csv or a file of one cast is one profile for every ping. A Section time that cannot be
/// read, or two casts at one time, are refused with the line.
inline constexpr const char* kLeapSecondsList = "/usr/share/zoneinfo/leap-seconds.list";
SoundSpeedCasts read_svp_casts(const std::filesystem::path& file, CastSelection selection,
                               const std::filesystem::path& leap_seconds = kLeapSecondsList);
/// The UTC time (s since 1970, POSIX: without leap seconds) of a CARIS Section line, or nullopt.
std::optional<std::int64_t> caris_section_utc_s(std::string_view section);
/// GPS time (ns since 1980-01-06 00:00, the sensor time base with an absolute GPS epoch) of a UTC
/// time, with the IERS leap-second list as Debian's tzdata installs it (GPS = TAI - 19 s).
/// Throws ReplayError when the list cannot be read or the time precedes the GPS epoch.
std::int64_t gps_ns_from_utc(std::int64_t utc_s, const std::filesystem::path& leap_seconds = kLeapSecondsList);
/// SBET: 17 little-endian float64 per record (time of week s, lat, lon rad, height m, 3 velocities,
/// roll, pitch, platform heading, wander angle rad, 3 accelerations, 3 angular rates). Heading is
/// platform heading minus wander angle. time_offset_s is added to the time of week.
std::vector<InsSample> read_sbet(const std::filesystem::path& file, std::int64_t time_offset_ns,
                                 const InsDefaults& defaults, const TimeSelection& select = {});
/// An SBET's companion smrmsg (POSPac's "smoothed RMS error messages"): 10 little-endian float64
/// per record: time of week (s), north, east, down position RMS (m), north, east, down velocity
/// RMS (m/s), roll, pitch, heading RMS (arc minutes). Field order and units as NOAA's sbet.py
/// (G. Rice) documents them. Returns the per-epoch sigmas, SI (radians, metres).
struct InsSigmaEpoch {
  std::int64_t time_ns = 0;
  Eigen::Vector3d sigma_attitude_rad = Eigen::Vector3d::Zero();  // roll, pitch, heading
  Eigen::Vector3d sigma_position_m = Eigen::Vector3d::Zero();    // north, east, down
};
std::vector<InsSigmaEpoch> read_smrmsg(const std::filesystem::path& file, std::int64_t time_offset_ns);
/// Gives each INS solution the sigmas of the latest smrmsg epoch at or before it (the first
/// epoch's before it); returns how many solutions lay outside the smrmsg's span by more than 10 s
/// (they keep the nearest epoch's sigmas).
std::size_t apply_ins_sigmas(std::span<InsSample> ins, const std::vector<InsSigmaEpoch>& sigmas);

/// The offset from an SBET's time of week to the sensor time base, exactly in nanoseconds: the
/// GPS week (604800 s each) plus offset_s (ins.sbet_time_offset_s). The seconds are split into
/// whole seconds and a fraction before the product, so an offset near 1e9 s keeps its
/// nanoseconds (a double product near 1e18 ns would round to 256 ns).
std::int64_t sbet_offset_ns(double offset_s, std::optional<int> gps_week = std::nullopt);

void write_ins_csv(const std::filesystem::path& file, const std::vector<InsSample>& ins);
void write_returns_csv(const std::filesystem::path& file, const std::vector<ReturnSample>& returns);
/// Beams of one ping are consecutive samples of one time; pings are numbered from 0 in order.
void write_pings_csv(const std::filesystem::path& file, const std::vector<ReturnSample>& beams,
                     const std::vector<double>& twtt_s = {});
void write_sbet(const std::filesystem::path& file, const std::vector<InsSample>& ins,
                std::int64_t time_offset_ns);

/// The readers above as streams read again from the start on every pass (the streaming batch,
/// calibrate_batch over streams): the same checks, errors and selection; read_returns_csv,
/// read_ins_csv and read_sbet are built on them. Memory: the CSV library's buffer.
class ReturnsCsvStream final : public ReturnStream {
 public:
  explicit ReturnsCsvStream(std::filesystem::path file, TimeSelection select = {});
  ~ReturnsCsvStream() override;
  void rewind() override;
  std::size_t read(std::span<ReturnSample> out) override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

class InsCsvStream final : public InsStream {
 public:
  InsCsvStream(std::filesystem::path file, const InsDefaults& defaults, TimeSelection select = {});
  ~InsCsvStream() override;
  void rewind() override;
  std::size_t read(std::span<InsSample> out) override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

class SbetStream final : public InsStream {
 public:
  SbetStream(std::filesystem::path file, std::int64_t time_offset_ns, const InsDefaults& defaults,
             TimeSelection select = {});
  ~SbetStream() override;
  void rewind() override;
  std::size_t read(std::span<InsSample> out) override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// An INS stream with an smrmsg's sigmas applied to each solution (apply_ins_sigmas).
class InsSigmaStream final : public InsStream {
 public:
  InsSigmaStream(InsStream& inner, std::vector<InsSigmaEpoch> sigmas) : inner_(inner), sigmas_(std::move(sigmas)) {}
  void rewind() override { inner_.rewind(); }
  std::size_t read(std::span<InsSample> out) override;
  /// Solutions more than 10 s outside the smrmsg's span in the last full pass.
  std::size_t outside() const { return outside_; }

 private:
  InsStream& inner_;
  std::vector<InsSigmaEpoch> sigmas_;
  std::size_t outside_ = 0, outside_pass_ = 0;
};

/// Reads the inner stream ahead on a second thread, up to three chunks while the caller works
/// on the last (parsing CSV costs as much as adjusting the returns). A read smaller than the
/// chunk takes part of it, the next read the rest. Errors of the inner stream are rethrown by
/// read(), in their place in the stream.
class PrefetchingReturnStream final : public ReturnStream {
 public:
  explicit PrefetchingReturnStream(ReturnStream& inner, std::size_t chunk = 65'536);
  ~PrefetchingReturnStream() override;
  void rewind() override;
  std::size_t read(std::span<ReturnSample> out) override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The first pass of the inner stream is also written, as packed binary records of 32 bytes,
/// to an unlinked scratch file in `dir`; later passes read that file instead of parsing the
/// source again (a 5-hour, 10 kHz sortie: 5.8 GB, where its returns.csv is 7.7 GB of text). If the
/// file cannot be created or written (no such directory, a full disk), problem() says why, the
/// file is given up (its space freed) and every pass reads the source again: slower, never
/// different.
class ScratchReturnStream final : public ReturnStream {
 public:
  ScratchReturnStream(ReturnStream& inner, const std::filesystem::path& dir);
  ~ScratchReturnStream() override;
  void rewind() override;
  std::size_t read(std::span<ReturnSample> out) override;
  /// Why the scratch file is not used; empty while it is.
  const std::string& problem() const;
  /// Whether the later passes read the scratch file.
  bool complete() const;
  std::uint64_t bytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The same for INS solutions, as packed records of 104 bytes (a 5-hour sortie at 200 Hz:
/// 375 MB): later passes read them instead of parsing ins.csv again.
class ScratchInsStream final : public InsStream {
 public:
  ScratchInsStream(InsStream& inner, const std::filesystem::path& dir);
  ~ScratchInsStream() override;
  void rewind() override;
  std::size_t read(std::span<InsSample> out) override;
  const std::string& problem() const;
  bool complete() const;
  std::uint64_t bytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// truth.csv: time_s and one column per parameter in display units (boresight_roll_deg, ...).
struct TruthRow {
  std::int64_t time_ns;
  ParamVector values;
};
void write_truth_csv(const std::filesystem::path& file, const std::vector<TruthRow>& rows);
std::vector<TruthRow> read_truth_csv(const std::filesystem::path& file);

}  // namespace calmon
