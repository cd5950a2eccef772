// Drift detection: is the calibration confidently outside its operational bounds?
//
// Per parameter, with reference r (sigma s_r), tolerance tol, and the window estimate x (sigma s):
//   T = (|x - r| - tol) / sqrt(s^2 + s_r^2)
// drift when T > k_drift, warning when T > k_warning, nominal otherwise, unobservable when the
// window cannot judge it (not observable, no usable block, or its covariance not yet
// calibrated), and blind when it has been unjudged for longer than blind_after_s of sensor time:
// a monitor that cannot see says so, with the reason and what would help, and the blind state
// clears as soon as the parameter is judged again. A new state must hold for `persistence` consecutive evaluations
// before it is entered; leaving drift (warning) needs T below k_drift (k_warning) minus
// hysteresis for `clear_persistence` evaluations, so one bad window neither raises nor drops an
// alert, and an alert does not flap. A joint chi-square of (x - r) over the observable parameters is
// reported beside, against its 1 - chi2_alpha quantile.
#pragma once

#include "calmon/params.hpp"
#include "calmon/statistics.hpp"
#include "calmon/window.hpp"

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace calmon {

enum class ParamState : std::uint8_t { unobservable, nominal, warning, drift, blind };
std::string_view to_string(ParamState s);

struct DriftOptions {
  double k_drift = 4.0;
  double k_warning = 3.0;
  int persistence = 3;
  int clear_persistence = 5;
  double hysteresis = 1.0;
  double chi2_alpha = 1e-3;
  double blind_after_s = 120.0;   // unjudged this long (sensor time) while data flow: blind
  // A judged parameter stays judged while the only objection is a sigma within this factor of
  // its observability bound, so that one near its bound does not flap.
  double observability_hysteresis = 1.25;
};

/// Why the monitor's data cannot decide anything at the moment (empty when they can): from the
/// monitor, which sees the excluded blocks and the dropped returns.
struct DataProblem {
  std::string kind;     // short, stable key ("ins_gap", "rough_sea", ...): changes of it are news
  std::string reason;   // for a person, with the figures of the moment
  std::string advice;
};

struct Alert {
  std::int64_t time_ns = 0;
  Param param = Param::boresight_roll;
  ParamState level = ParamState::nominal;
  ParamState previous = ParamState::nominal;
  double estimate = 0.0;        // SI/radians
  double sigma = 0.0;
  double reference = 0.0;
  double reference_sigma = 0.0;
  double tolerance = 0.0;
  double bound = 0.0;           // tolerance + k_drift * combined sigma
  double statistic = 0.0;       // T
  double vertical_effect_m = 0.0;  // largest height error over the scan this deviation causes
  std::string message;
  std::string reason;           // blind / unobservable: why the parameter is not judged
  std::string advice;           // what would help
};

struct ParamStatus {
  ParamState state = ParamState::unobservable;
  double statistic = 0.0;
};

struct JointTest {
  double chi2 = 0.0;
  int dof = 0;
  double threshold = 0.0;
  bool exceeded = false;
};

class DriftDetector {
 public:
  DriftDetector(const ParamVector& reference, const ParamVector& reference_sigma,
                const ParamVector& tolerance, DriftOptions options);

  /// Evaluates one window estimate; returns an alert for every state change.
  /// vertical_per_unit[i]: largest height change over the scan per unit of parameter i.
  std::vector<Alert> update(const WindowEstimate& estimate, const ParamVector& vertical_per_unit,
                            const DataProblem& data = {});
  /// New reference and tolerances (SIGHUP); states are kept and re-evaluated on the next update.
  void set_reference(const ParamVector& reference, const ParamVector& reference_sigma,
                     const ParamVector& tolerance);

  const ParamStatus& status(Param p) const { return status_[static_cast<std::size_t>(index(p))]; }
  const JointTest& joint() const { return joint_; }
  const ParamVector& reference() const { return reference_; }
  const ParamVector& reference_sigma() const { return reference_sigma_; }
  const ParamVector& tolerance() const { return tolerance_; }
  const DriftOptions& options() const { return opt_; }

 private:
  struct Track {
    ParamState candidate = ParamState::unobservable;
    int count = 0;
    bool seen = false;                 // an update has been made
    std::int64_t unjudged_since_ns = 0;
  };
  ParamVector reference_, reference_sigma_, tolerance_;
  DriftOptions opt_;
  std::array<ParamStatus, kNumParams> status_{};
  std::array<Track, kNumParams> track_{};
  JointTest joint_;
};


/// The default operational tolerances: 0.005 degree, 5 cm, 1 ms, and 0.05 degree for
/// boresight_yaw. Roll and pitch tilt the scan and so move heights (0.005 degree: 1.3 cm at the
/// edge of a 145 m scan ring); yaw turns it about the vertical and moves positions only (0.05
/// degree: 13 cm at the edge).
ParamVector default_tolerance();

/// The operator's one-line text of an alert (unjudged_s: how long the parameter has not been judged).
std::string alert_message(const Alert& alert, double unjudged_s = 0.0);

/// Largest |d height / d parameter| over a full scan at level attitude and the given range.
ParamVector vertical_sensitivity(const SensorModel& sensor, const ParamVector& x, double range_m);

}  // namespace calmon
