// Analytic partials of the geolocation and of the surface condition against central differences,
// for every one of the 13 parameters and 8 observables, for both sensor models.
#include "calmon/block_statistics.hpp"
#include "calmon/kernel_clone.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/observation.hpp"

#include <gtest/gtest.h>

#include <cstdlib>
#include <numbers>
#include <random>
#include <string>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
// Step 1e-5 (rad, m or s): truncation ~h^2 |f'''| / 6 < 1e-7 for |f'''| ~ 500 m; rounding
// ~eps |f| / h = 1e-8 for |f| ~ 500 m. We allow 2e-6 relative to max(1, |partial|).
constexpr double kStep = 1e-5;
constexpr double kTolerance = 2e-6;

struct Case {
  ParamVector x;
  Observation obs;
  double roll, pitch, heading;
  SurfaceSegment surface;
};

Case random_case(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Case c;
  for (Param p : all_params()) {
    const double scale = kind(p) == ParamKind::angle ? 5 * kDeg : kind(p) == ParamKind::length ? 1.5 : 0.01;
    c.x[index(p)] = scale * u(rng);
  }
  c.roll = 8 * kDeg * u(rng);
  c.pitch = 8 * kDeg * u(rng);
  c.heading = std::numbers::pi * u(rng);
  c.obs.range_m = 420.0 + 30.0 * u(rng);
  c.obs.scan_angle_rad = std::numbers::pi * u(rng);
  set_attitude(c.obs, c.roll, c.pitch, c.heading);
  c.obs.v_n_mps = {60.0 * u(rng), 60.0 * u(rng), 2.0 * u(rng)};
  c.obs.omega_b_radps = {0.05 * u(rng), 0.05 * u(rng), 0.05 * u(rng)};
  c.obs.height_m = 380.0;
  c.obs.north_m = 500.0 * u(rng);
  c.obs.east_m = 500.0 * u(rng);
  c.obs.radii = local_radii(0.4, 380.0);
  c.obs.latency_lin_s = c.x[index(Param::time_latency)] + 0.002 * u(rng);  // first-order term active
  c.surface = {-20.0, 2e-4 * u(rng), 2e-4 * u(rng)};
  return c;
}

// Perturbs observable k of a case by h (attitude through the angles, position of the INS point).
Observation perturbed(const Case& c, int k, double h) {
  Observation o = c.obs;
  switch (static_cast<Observable>(k)) {
    case Observable::range: o.range_m += h; break;
    case Observable::scan_angle: o.scan_angle_rad += h; break;
    case Observable::roll: set_attitude(o, c.roll + h, c.pitch, c.heading); break;
    case Observable::pitch: set_attitude(o, c.roll, c.pitch + h, c.heading); break;
    case Observable::heading: set_attitude(o, c.roll, c.pitch, c.heading + h); break;
    case Observable::north: o.north_m += h; break;
    case Observable::east: o.east_m += h; break;
    case Observable::down: o.height_m -= h; break;
  }
  return o;
}

// Absolute position of the return: INS point plus offset (down = -height).
Eigen::Vector3d absolute(const SensorModel& s, const ParamVector& x, const Observation& o) {
  return Eigen::Vector3d(o.north_m, o.east_m, -o.height_m) + geolocate(s, x, o);
}

void expect_close(double analytic, double numeric, const std::string& what) {
  EXPECT_NEAR(analytic, numeric, kTolerance * std::max(1.0, std::abs(analytic))) << what;
}

class Jacobians : public ::testing::TestWithParam<int> {};

TEST_P(Jacobians, GeolocationAndConditionMatchCentralDifferences) {
  const PalmerScanner palmer(20 * kDeg);
  const MultibeamFan fan;
  const SensorModel& sensor = GetParam() == 0 ? static_cast<const SensorModel&>(palmer) : fan;
  std::mt19937_64 rng(100 + static_cast<unsigned>(GetParam()));
  ParamMask all{};
  all.fill(true);
  for (int trial = 0; trial < 50; ++trial) {
    const Case c = random_case(rng);
    GeolocationJacobians jac;
    geolocate(sensor, c.x, c.obs, &jac);
    Condition cond;
    surface_condition(sensor, c.x, c.obs, c.surface, all, cond);
    auto g = [&](const ParamVector& x, const Observation& o, const SurfaceSegment& s) {
      Condition k;
      surface_condition(sensor, x, o, s, all, k, false);
      return k.misclosure_m;
    };
    for (Param p : all_params()) {
      ParamVector xp = c.x, xm = c.x;
      xp[index(p)] += kStep;
      xm[index(p)] -= kStep;
      const Eigen::Vector3d num =
          (absolute(sensor, xp, c.obs) - absolute(sensor, xm, c.obs)) / (2 * kStep);
      for (int r = 0; r < 3; ++r) {
        expect_close(jac.d_dparams(r, index(p)), num[r], std::string(name(p)) + " row " + std::to_string(r));
      }
      expect_close(cond.d_dparams[index(p)],
                   (g(xp, c.obs, c.surface) - g(xm, c.obs, c.surface)) / (2 * kStep),
                   std::string("condition ") + std::string(name(p)));
    }
    for (int k = 0; k < kNumObservables; ++k) {
      const Observation op = perturbed(c, k, kStep), om = perturbed(c, k, -kStep);
      const Eigen::Vector3d num = (absolute(sensor, c.x, op) - absolute(sensor, c.x, om)) / (2 * kStep);
      for (int r = 0; r < 3; ++r) {
        expect_close(jac.d_dobservables(r, k), num[r], "observable " + std::to_string(k));
      }
      expect_close(cond.d_dobservables[k], (g(c.x, op, c.surface) - g(c.x, om, c.surface)) / (2 * kStep),
                   "condition observable " + std::to_string(k));
    }
    for (int k = 0; k < 3; ++k) {
      SurfaceSegment sp = c.surface, sm = c.surface;
      double* fp = k == 0 ? &sp.height_m : k == 1 ? &sp.tilt_north_rad : &sp.tilt_east_rad;
      double* fm = k == 0 ? &sm.height_m : k == 1 ? &sm.tilt_north_rad : &sm.tilt_east_rad;
      *fp += kStep;
      *fm -= kStep;
      expect_close(cond.d_dsurface[k], (g(c.x, c.obs, sp) - g(c.x, c.obs, sm)) / (2 * kStep),
                   "surface " + std::to_string(k));
    }
  }
}

// A sensor model the geolocator does not know: its beam is reached through the virtual call.
class WrappedPalmer final : public SensorModel {
 public:
  explicit WrappedPalmer(double nadir) : p_(nadir) {}
  BeamTerms terms(double a, double n) const override { return p_.terms(a, n); }
  Beam beam(double az, const BeamTerms& t) const override { return p_.beam(az, t); }
  using SensorModel::beam;
  Eigen::Matrix3d offset_rotation(double a) const override { return p_.offset_rotation(a); }
  Eigen::Matrix3d offset_rotation_derivative(double a) const override { return p_.offset_rotation_derivative(a); }
  std::string_view name() const override { return "wrapped"; }
  ParamMask applicable() const override { return p_.applicable(); }

 private:
  PalmerScanner p_;
};

// The sensors the kernels' tests run on (the suite's parameter: 0 Palmer, 1 fan; and a Palmer
// without an inline beam, which takes the kernels' general path) and the parameter sets they
// are tried with: the boresight alone, all 13, and four that enter linearly.
struct KernelCases {
  PalmerScanner palmer{20 * kDeg};
  MultibeamFan fan;
  WrappedPalmer wrapped{20 * kDeg};
  ParamMask boresight = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  ParamMask all = [] {
    ParamMask m;
    m.fill(true);
    return m;
  }();
  ParamMask linear = mask_of({Param::lever_arm_x, Param::range_bias, Param::time_latency, Param::ins_vessel_yaw});
  const SensorModel& sensor(int which) const { return which == 0 ? static_cast<const SensorModel&>(palmer) : fan; }
};

// The batch's weighing as the kernels' tests vary it by trial: a rough sea on two trials of
// three, and the slow INS errors modelled on odd trials.
AdjustmentOptions weighing_options(int trial) {
  AdjustmentOptions opt;
  opt.sigma_range_m = 0.02;
  opt.sigma_scan_angle_rad = 1e-4;
  opt.surface_roughness_m = trial % 3 ? 0.25 : 0.0;
  if (trial % 2) {
    opt.ins_correlated_attitude_sigma_rad = {0.003 * kDeg, 0.003 * kDeg, 0.008 * kDeg};
    opt.ins_correlated_position_sigma_m = {0.05, 0.05, 0.08};
  }
  return opt;
}

// The window's fast per-return kernel against the plain condition() it shortcuts, for the
// layouts of three boresight angles, of all parameters and of linear parameters only, on each
// sensor model (and one reached only through its virtual beam), with the beam from the cached
// cosine and sine of the scan angle (on odd trials a stale cache, which the kernel must not
// use). The same algebra in another order and, on an AVX2 machine, with fused multiply-adds:
// agreement to 1e-12 of max(1, |entry|) (the entries reach some 500 m; double rounding is 1e-16
// of that). The weight's variance from the row against the batch's from the Condition: 1e-12 of it.
TEST_P(Jacobians, WindowRowEqualsTheCondition) {
  const KernelCases cases;
  const SensorModel& sensor = cases.sensor(GetParam());
  const WrappedPalmer& wrapped = cases.wrapped;
  std::mt19937_64 rng(200 + static_cast<unsigned>(GetParam()));
  const ParamMask &boresight = cases.boresight, &all = cases.all, &linear = cases.linear;
  for (const SensorModel* model : {&sensor, static_cast<const SensorModel*>(&wrapped)}) {
    for (const ParamMask& estimate : {boresight, all, linear}) {
      const ParameterLayout layout = make_layout(estimate, *model);
      for (int trial = 0; trial < 50; ++trial) {
        const Case c = random_case(rng);
        const Geolocator geo(*model, c.x);
        Condition cond;
        geo.condition(c.obs, c.surface, layout.needed, cond, true, layout.rotation);
        // The kernel on the same return with its scan angle's cosine and sine cached (the
        // aligner's observations), on odd trials with a stale cache: the angle moved after it.
        Observation fast = c.obs;
        set_scan_angle(fast, trial % 2 ? c.obs.scan_angle_rad - 0.3 : c.obs.scan_angle_rad);
        fast.scan_angle_rad = c.obs.scan_angle_rad;
        std::array<double, kMaxAccumulation> row{};
        WindowRowExtras x;
        const double g = geo.window_row(fast, c.surface, layout.linear, layout.rotation, row.data(), x);
        // The condition's entries in the row's layout (BlockAccumulator::add_row).
        std::vector<double> want;
        if (layout.rotation) want.insert(want.end(), cond.d_drotation.data(), cond.d_drotation.data() + 9);
        for (Param q : layout.linear) want.push_back(cond.d_dparams[index(q)]);
        for (int i = 0; i < 3; ++i) want.push_back(cond.d_dsurface[i]);
        for (int i = 0; i < 3; ++i) want.push_back(cond.d_dobservables[static_cast<int>(Observable::roll) + i]);
        want.push_back(cond.misclosure_m);
        ASSERT_EQ(static_cast<int>(want.size()), layout.features() + 7);
        auto near = [](double a, double b) { return std::abs(a - b) <= 1e-12 * std::max(1.0, std::abs(b)); };
        for (std::size_t i = 0; i < want.size(); ++i) EXPECT_PRED2(near, row[i], want[i]) << model->name() << " entry " << i;
        EXPECT_PRED2(near, g, cond.misclosure_m);
        EXPECT_PRED2(near, x.point_height_m, cond.point_height_m);
        EXPECT_PRED2(near, std::sqrt(x.along_track_offset_sq_m2), cond.along_track_offset_m);
        EXPECT_PRED2(near, x.dg_drange, cond.d_dobservables[static_cast<int>(Observable::range)]);
        EXPECT_PRED2(near, x.dg_dangle, cond.d_dobservables[static_cast<int>(Observable::scan_angle)]);

        // The variance the window weights the return with, from its row, against the batch's
        // (linearise_return, from the Condition): INS sigmas of an interpolated pose, with
        // the slow INS part modelled on odd trials. No roughness, so the batch's weight is the
        // inverse variance itself.
        AdjustmentOptions opt;
        opt.estimate = estimate;
        opt.sigma_range_m = 0.02;
        opt.sigma_scan_angle_rad = 1e-4;
        opt.surface_roughness_m = 0.0;
        if (trial % 2) {
          opt.ins_correlated_attitude_sigma_rad = {0.003 * kDeg, 0.003 * kDeg, 0.008 * kDeg};
          opt.ins_correlated_position_sigma_m = {0.05, 0.05, 0.08};
        }
        Observation o = fast;
        o.sigma_attitude_rad = {0.005 * kDeg * (1.0 + 0.5 * (trial % 3)), 0.005 * kDeg, 0.02 * kDeg};
        o.sigma_position_m = {0.1, 0.12, 0.2 + 0.01 * trial};
        o.ins_start_ns = 1'000'000'000;
        o.ins_end_ns = 1'005'000'000;
        o.ins_fraction = (trial % 7) / 6.0;
        LinearisedReturn lr;
        linearise_return(geo, o, c.surface, select(estimate, *model), opt, lr);
        const bool slow = trial % 2;
        const Eigen::Vector3d sigma_att =
            slow ? white_ins_sigma(o.sigma_attitude_rad, opt.ins_correlated_attitude_sigma_rad) : o.sigma_attitude_rad;
        const Eigen::Vector3d sigma_pos =
            slow ? white_ins_sigma(o.sigma_position_m, opt.ins_correlated_position_sigma_m) : o.sigma_position_m;
        const double var = window_row_variance(x, row.data() + layout.features() + 3, c.surface, sigma_att.cwiseAbs2(),
                                               sigma_pos.cwiseAbs2(), opt.sigma_range_m, opt.sigma_scan_angle_rad,
                                               ins_interpolation_variance_factor(o));
        // The sigmas the honest sums take are the white ones (to rounding of their square root).
        for (int j = 0; j < 3; ++j) {
          EXPECT_NEAR(lr.sigma_ins[j], sigma_att[j], 1e-15 * sigma_att[j]) << model->name() << " trial " << trial;
          EXPECT_NEAR(lr.sigma_ins[3 + j], sigma_pos[j], 1e-15 * sigma_pos[j]) << model->name() << " trial " << trial;
        }
        EXPECT_NEAR(var, 1.0 / lr.weight, 1e-12 * var) << model->name() << " trial " << trial;
      }
    }
  }
}

// The two-thread monitor leaves a batch's scan cosines and sines to the window's thread when the
// aligner's thread is the slower (Monitor::hand_over), and the two threads must still make the
// one-thread updates to the bit: the window's row, and the batch's condition, of a return whose
// trigonometry the aligner left out equal those of the same return with it cached, exactly
// (no tolerance: the geolocator takes the same functions of the same angle, then the same
// algebra). Palmer and fan, three layouts, 200 returns each.
TEST_P(Jacobians, WindowRowIsTheSameWhicheverThreadTookTheScanTrigonometry) {
  const KernelCases cases;
  const SensorModel& sensor = cases.sensor(GetParam());
  std::mt19937_64 rng(300 + static_cast<unsigned>(GetParam()));
  for (const ParamMask& estimate : {cases.boresight, cases.all, cases.linear}) {
    const ParameterLayout layout = make_layout(estimate, sensor);
    for (int trial = 0; trial < 200; ++trial) {
      const Case c = random_case(rng);
      const Geolocator geo(sensor, c.x);
      Observation cached = c.obs;
      set_scan_angle(cached, c.obs.scan_angle_rad);
      Observation left = c.obs;
      left.scan_trig_of_rad = std::numeric_limits<double>::quiet_NaN();
      std::array<double, kMaxAccumulation> row_cached{}, row_left{};
      WindowRowExtras x_cached, x_left;
      const double g_cached = geo.window_row(cached, c.surface, layout.linear, layout.rotation, row_cached.data(), x_cached);
      const double g_left = geo.window_row(left, c.surface, layout.linear, layout.rotation, row_left.data(), x_left);
      EXPECT_EQ(g_cached, g_left) << sensor.name() << " trial " << trial;
      for (int i = 0; i < layout.features() + 7; ++i) EXPECT_EQ(row_cached[i], row_left[i]) << sensor.name() << " entry " << i;
      EXPECT_EQ(x_cached.point_height_m, x_left.point_height_m);
      EXPECT_EQ(x_cached.dg_dangle, x_left.dg_dangle);
      Condition a, b;
      geo.condition(cached, c.surface, layout.needed, a, true, layout.rotation);
      geo.condition(left, c.surface, layout.needed, b, true, layout.rotation);
      EXPECT_EQ(a.misclosure_m, b.misclosure_m);
      for (int i = 0; i < kNumParams; ++i) EXPECT_EQ(a.d_dparams[i], b.d_dparams[i]) << sensor.name() << " param " << i;
    }
  }
}

// The batch's linearisation (linearise_return, on Geolocator::window_row) against its plain
// reference (linearise_return_reference, on Geolocator::condition) on the same return: every
// entry to 1e-12 of max(1, |entry|), for the reason WindowRowEqualsTheCondition gives (the same
// algebra, in another order and with fused multiply-adds on an AVX2 machine). A row entry
// swapped with another, a sign or a tilt left out of the INS columns fails it by orders of
// magnitude more.
TEST_P(Jacobians, BatchLinearisationEqualsItsReference) {
  const KernelCases cases;
  const SensorModel& sensor = cases.sensor(GetParam());
  const WrappedPalmer& wrapped = cases.wrapped;
  std::mt19937_64 rng(300 + static_cast<unsigned>(GetParam()));
  const ParamMask &boresight = cases.boresight, &all = cases.all;
  auto near = [](double a, double b) { return std::abs(a - b) <= 1e-12 * std::max(1.0, std::abs(b)); };
  for (const SensorModel* model : {&sensor, static_cast<const SensorModel*>(&wrapped)}) {
    for (const ParamMask& estimate : {boresight, all}) {
      const Selection sel = select(estimate, *model);
      ASSERT_GT(sel.n(), 0);
      for (int trial = 0; trial < 50; ++trial) {
        const Case c = random_case(rng);
        const Geolocator geo(*model, c.x);
        const AdjustmentOptions opt = weighing_options(trial);
        Observation o = c.obs;
        o.sigma_attitude_rad = {0.005 * kDeg, 0.006 * kDeg, 0.02 * kDeg};
        o.sigma_position_m = {0.1, 0.12, 0.2};
        o.ins_start_ns = 1'000'000'000;
        o.ins_end_ns = 1'005'000'000;
        o.ins_fraction = (trial % 7) / 6.0;
        LinearisedReturn fast, plain;
        linearise_return(geo, o, c.surface, sel, opt, fast);
        linearise_return_reference(geo, o, c.surface, sel, opt, plain);
        const std::string what = std::string(model->name()) + " trial " + std::to_string(trial);
        ASSERT_EQ(fast.a.size(), sel.n());
        for (int j = 0; j < sel.n(); ++j) EXPECT_PRED2(near, fast.a[j], plain.a[j]) << what << " A entry " << j;
        for (int j = 0; j < 3; ++j) EXPECT_PRED2(near, fast.d_dsurface[j], plain.d_dsurface[j]) << what;
        for (int j = 0; j < 6; ++j) EXPECT_PRED2(near, fast.d_ins[j], plain.d_ins[j]) << what << " INS column " << j;
        for (int j = 0; j < 6; ++j) EXPECT_EQ(fast.sigma_ins[j], plain.sigma_ins[j]) << what;
        EXPECT_PRED2(near, fast.misclosure_m, plain.misclosure_m) << what;
        EXPECT_PRED2(near, fast.point_height_m, plain.point_height_m) << what;
        EXPECT_NEAR(fast.weight, plain.weight, 1e-12 * plain.weight) << what;
        EXPECT_NEAR(fast.weight_sensor, plain.weight_sensor, 1e-12 * plain.weight_sensor) << what;
        EXPECT_PRED2(near, fast.z2, plain.z2) << what;
      }
    }
  }
}

// The batch's four-lane linearisation (linearise_returns4, on Geolocator::window_rows4) against
// linearise_return on each of its returns: the same operations in the same order, lane by lane
// (g++ contracts them to fused multiply-adds alike in the scalar and the vector code), so every
// entry is equal to the bit. Each lane has its own return and surface, so a lane's value taken
// from another's, or a row entry misplaced, fails it. Where the four-lane form does not apply
// (a sensor without an inline beam, a stale cosine), it says so and writes nothing.
TEST_P(Jacobians, FourLanesEqualOneByOne) {
  const KernelCases cases;
  const SensorModel& sensor = cases.sensor(GetParam());
  const WrappedPalmer& wrapped = cases.wrapped;
  std::mt19937_64 rng(400 + static_cast<unsigned>(GetParam()));
  const ParamMask &boresight = cases.boresight, &all = cases.all, &linear = cases.linear;
  for (const ParamMask& estimate : {boresight, all, linear}) {
    const Selection sel = select(estimate, sensor);
    ASSERT_GT(sel.n(), 0);
    for (int trial = 0; trial < 50; ++trial) {
      const Case c = random_case(rng);  // its parameters; the four returns are drawn below
      const Geolocator geo(sensor, c.x);
      const AdjustmentOptions opt = weighing_options(trial);
      std::array<Observation, 4> obs;
      std::array<SurfaceSegment, 4> surfaces;
      for (int l = 0; l < 4; ++l) {
        const Case r = random_case(rng);
        Observation& o = obs[static_cast<std::size_t>(l)];
        o = r.obs;
        o.latency_lin_s = c.x[index(Param::time_latency)] + (r.obs.latency_lin_s - r.x[index(Param::time_latency)]);
        set_scan_angle(o, r.obs.scan_angle_rad);
        o.sigma_attitude_rad = {0.005 * kDeg * (1 + l), 0.006 * kDeg, 0.02 * kDeg};
        o.sigma_position_m = {0.1, 0.12 + 0.01 * l, 0.2};
        o.ins_start_ns = l == 3 ? 0 : 1'000'000'000;  // lane 3: the interval unknown
        o.ins_end_ns = l == 3 ? 0 : 1'005'000'000;
        o.ins_fraction = ((trial + l) % 7) / 6.0;
        surfaces[static_cast<std::size_t>(l)] = r.surface;
        surfaces[static_cast<std::size_t>(l)].height_m += l;
      }
      const Observation* op[4] = {&obs[0], &obs[1], &obs[2], &obs[3]};
      const SurfaceSegment* sp[4] = {&surfaces[0], &surfaces[1], &surfaces[2], &surfaces[3]};
      LinearisedReturn lanes[4];
      LinearisedReturn* out[4] = {&lanes[0], &lanes[1], &lanes[2], &lanes[3]};
      ASSERT_TRUE(linearise_returns4(geo, op, sp, sel, opt, out)) << sensor.name();
      for (int l = 0; l < 4; ++l) {
        LinearisedReturn one;
        linearise_return(geo, obs[static_cast<std::size_t>(l)], surfaces[static_cast<std::size_t>(l)], sel, opt, one);
        const LinearisedReturn& v = lanes[l];
        const std::string what = std::string(sensor.name()) + " trial " + std::to_string(trial) + " lane " + std::to_string(l);
        ASSERT_EQ(v.a.size(), sel.n()) << what;
        for (int j = 0; j < sel.n(); ++j) EXPECT_EQ(v.a[j], one.a[j]) << what << " A entry " << j;
        for (int j = 0; j < 3; ++j) EXPECT_EQ(v.d_dsurface[j], one.d_dsurface[j]) << what;
        for (int j = 0; j < 6; ++j) EXPECT_EQ(v.d_ins[j], one.d_ins[j]) << what << " INS column " << j;
        for (int j = 0; j < 6; ++j) EXPECT_EQ(v.sigma_ins[j], one.sigma_ins[j]) << what;
        EXPECT_EQ(v.misclosure_m, one.misclosure_m) << what;
        EXPECT_EQ(v.point_height_m, one.point_height_m) << what;
        EXPECT_EQ(v.weight, one.weight) << what;
        EXPECT_EQ(v.weight_sensor, one.weight_sensor) << what;
        EXPECT_EQ(v.z2, one.z2) << what;
      }
      if (trial == 0) {
        // Where it does not apply: nothing written.
        LinearisedReturn untouched[4];
        LinearisedReturn* u[4] = {&untouched[0], &untouched[1], &untouched[2], &untouched[3]};
        EXPECT_FALSE(linearise_returns4(Geolocator(wrapped, c.x), op, sp, select(estimate, wrapped), opt, u));
        std::array<Observation, 4> stale = obs;
        stale[2].scan_angle_rad += 0.3;  // the cached cosine and sine are another angle's
        const Observation* st[4] = {&stale[0], &stale[1], &stale[2], &stale[3]};
        EXPECT_FALSE(linearise_returns4(geo, st, sp, sel, opt, u));
        for (const auto& lr : untouched) EXPECT_EQ(lr.misclosure_m, 0.0);
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(SensorModels, Jacobians, ::testing::Values(0, 1));

// The clone of the per-return kernels that this run's kernel tests exercise.
// tests/kernel_clones.sh runs them on emulated CPUs and names the clone each must reach
// (CALMON_EXPECT_CLONE): a run that took another clone would test other code than it says.
// Without a name, the CPU's best clone by its feature levels.
TEST(KernelClone, IsTheOneThisCpuCallsFor) {
  const std::string clone(kernel_clone());
  if (const char* want = std::getenv("CALMON_EXPECT_CLONE")) {
    EXPECT_EQ(clone, want);
    return;
  }
  if (clone == "single") GTEST_SKIP() << "the kernels are compiled once in this build";
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
  __builtin_cpu_init();
  const char* best = __builtin_cpu_supports("x86-64-v4")   ? "x86-64-v4"
                     : __builtin_cpu_supports("x86-64-v3") ? "x86-64-v3"
                                                           : "x86-64";
  EXPECT_EQ(clone, best);
#endif
}

TEST(SensorModels, BeamsFollowTheConventions) {
  const double nu = 20 * kDeg, az = 0.7;
  const Beam b = PalmerScanner(nu).beam(az, 0.0, 0.0);
  EXPECT_TRUE(b.u_s.isApprox(Eigen::Vector3d(std::sin(nu) * std::cos(az), std::sin(nu) * std::sin(az),
                                             std::cos(nu)), 1e-15));
  // Azimuth 90 degrees looks to starboard.
  EXPECT_GT(PalmerScanner(nu).beam(std::numbers::pi / 2, 0.0, 0.0).u_s.y(), 0.0);
  const double beta = 0.3;
  const Beam f = MultibeamFan().beam(beta, 0.0, 0.0);
  EXPECT_TRUE(f.u_s.isApprox(Eigen::Vector3d(0.0, std::sin(beta), std::cos(beta)), 1e-15));
  EXPECT_FALSE(MultibeamFan().applicable()[static_cast<std::size_t>(index(Param::nadir_angle_offset))]);
}

TEST(Geolocation, LevelNadirGeometry) {
  // Level, heading north, zero calibration: a beam at azimuth 0 lands ahead and below.
  Observation o;
  o.range_m = 100.0;
  o.scan_angle_rad = 0.0;
  set_attitude(o, 0, 0, 0);
  const Eigen::Vector3d d = geolocate(PalmerScanner(20 * kDeg), ParamVector::Zero(), o);
  EXPECT_NEAR(d.x(), 100.0 * std::sin(20 * kDeg), 1e-12);
  EXPECT_NEAR(d.y(), 0.0, 1e-12);
  EXPECT_NEAR(d.z(), 100.0 * std::cos(20 * kDeg), 1e-12);
}


// The aligner fills the attitude from the interpolated rotation without trigonometry; it must
// equal the angles' version (rounding, 1e-15) over any attitude an aircraft can have.
TEST(Observation, AttitudeFromTheRotationEqualsTheAnglesVersion) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int k = 0; k < 1000; ++k) {
    const double roll = 3.1 * u(rng), pitch = 1.5 * u(rng), heading = 3.1 * u(rng);
    Observation a, b;
    set_attitude(a, roll, pitch, heading);
    set_attitude(b, a.R_n_b);
    EXPECT_LT((a.R_n_b - b.R_n_b).cwiseAbs().maxCoeff(), 1e-15);
    EXPECT_LT((attitude_axes_n(a) - attitude_axes_n(b)).cwiseAbs().maxCoeff(), 1e-14) << roll << " " << pitch << " " << heading;
  }
}
}  // namespace
}  // namespace calmon
