// calmon's batch adjustment against Ceres Solver on the same observations (issue 10, goal 4).
//
// Both adjust boresight roll, pitch and yaw with one surface (height, north and east tilt) per
// 10 s segment, from the same prepared observations (calmon's georeferencing), with the same
// weights (linearise_return's at the start), the same tilt prior and the outlier gate off, on one
// thread. Ceres is given analytic Jacobians from the kernel calmon's batch linearises with
// (Geolocator::window_row, held to Geolocator::condition and so to numeric differentiation by
// the tests; residuals alone from condition without partials), the surfaces eliminated by a dense Schur
// complement (DENSE_SCHUR, surfaces in the first elimination group), Levenberg-Marquardt, and
// either one residual block per return or 64 returns of a segment per block.
//
// calmon's time is its whole adjust(): its passes, the Gauss-Newton iterations, the honest
// covariance (one more pass that Ceres does not make) and the observability analysis. Ceres'
// time is Solve() alone; building its problem is timed apart.
//
//   bench_ceres [seconds of a 10 kHz line ...]   (default 12 60 200: 0.12, 0.6 and 2 M returns)
#include "calmon/adjustment.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/observation.hpp"
#include "calmon/simulator.hpp"
#include "machine.hpp"

#include <ceres/ceres.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <numbers>
#include <optional>
#include <string>
#include <vector>

using namespace calmon;
using Clock = std::chrono::steady_clock;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// The Geolocator at the boresight Ceres evaluates: rebuilt when the boresight changes (Ceres
// evaluates every block at one point, so once per evaluation pass).
struct GeolocatorCache {
  const SensorModel* sensor = nullptr;
  ParamVector x = ParamVector::Zero();
  std::optional<Geolocator> geo;
  const Geolocator& at(const double* boresight) {
    if (!geo || x[0] != boresight[0] || x[1] != boresight[1] || x[2] != boresight[2]) {
      x[0] = boresight[0];
      x[1] = boresight[1];
      x[2] = boresight[2];
      geo.emplace(*sensor, x);
    }
    return *geo;
  }
};

// Residuals sqrt(w) g of `count` returns of one segment; parameter blocks: boresight (3),
// the segment's surface (height, tilt north, tilt east).
class ReturnsCost final : public ceres::CostFunction {
 public:
  ReturnsCost(const Observation* obs, const double* sqrt_w, int count, GeolocatorCache* cache, const ParamMask* needed)
      : obs_(obs), sqrt_w_(sqrt_w), count_(count), cache_(cache), needed_(needed) {
    set_num_residuals(count);
    mutable_parameter_block_sizes()->push_back(3);
    mutable_parameter_block_sizes()->push_back(3);
  }
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const Geolocator& geo = cache_->at(parameters[0]);
    const SurfaceSegment s{parameters[1][0], parameters[1][1], parameters[1][2]};
    const bool partials = jacobians != nullptr;
    if (!partials) {
      Condition c;
      for (int i = 0; i < count_; ++i) {
        geo.condition(obs_[i], s, *needed_, c, false);
        residuals[i] = sqrt_w_[i] * c.misclosure_m;
      }
      return true;
    }
    // With partials, the kernel calmon's batch linearises with (window_row): the row is
    // [d g / d(roll, pitch, yaw), d g / d(surface), d g / d(INS attitude), g].
    static constexpr std::array<Param, 3> kBoresight = {Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw};
    std::array<double, 10> row;
    WindowRowExtras extras;
    for (int i = 0; i < count_; ++i) {
      geo.window_row(obs_[i], s, kBoresight, false, row.data(), extras);
      const double sw = sqrt_w_[i];
      residuals[i] = sw * row[9];
      if (jacobians[0] != nullptr) {
        for (int j = 0; j < 3; ++j) jacobians[0][3 * i + j] = sw * row[static_cast<std::size_t>(j)];
      }
      if (jacobians[1] != nullptr) {
        for (int j = 0; j < 3; ++j) jacobians[1][3 * i + j] = sw * row[static_cast<std::size_t>(3 + j)];
      }
    }
    return true;
  }

 private:
  const Observation* obs_;
  const double* sqrt_w_;
  int count_;
  GeolocatorCache* cache_;
  const ParamMask* needed_;
};

// The tilt prior of a segment (AdjustmentOptions::tilt_prior_sigma_rad), as calmon applies it.
class TiltPrior final : public ceres::SizedCostFunction<2, 3> {
 public:
  explicit TiltPrior(double sigma) : inv_(1.0 / sigma) {}
  bool Evaluate(double const* const* p, double* r, double** J) const override {
    r[0] = inv_ * p[0][1];
    r[1] = inv_ * p[0][2];
    if (J != nullptr && J[0] != nullptr) {
      const double j[6] = {0.0, inv_, 0.0, 0.0, 0.0, inv_};
      std::copy(j, j + 6, J[0]);
    }
    return true;
  }

 private:
  double inv_;
};

struct CeresRun {
  double build_s = 0.0, solve_s = 0.0;
  int iterations = 0, residual_evaluations = 0, jacobian_evaluations = 0;
  ParamVector estimate = ParamVector::Zero();
  bool converged = false;
};

CeresRun run_ceres(const PalmerScanner& sensor, const std::vector<Observation>& obs, const std::vector<double>& sqrt_w,
                   const std::vector<SurfaceSegment>& start_surfaces, const AdjustmentOptions& o, int per_block) {
  CeresRun out;
  const auto t0 = Clock::now();
  GeolocatorCache cache;
  cache.sensor = &sensor;
  ParamMask needed{};
  for (int j = 0; j < 3; ++j) needed[static_cast<std::size_t>(j)] = true;
  double boresight[3] = {o.initial[0], o.initial[1], o.initial[2]};
  std::vector<std::array<double, 3>> surfaces(start_surfaces.size());
  for (std::size_t k = 0; k < surfaces.size(); ++k) {
    surfaces[k] = {start_surfaces[k].height_m, start_surfaces[k].tilt_north_rad, start_surfaces[k].tilt_east_rad};
  }
  ceres::Problem::Options po;
  po.cost_function_ownership = ceres::TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  problem.AddParameterBlock(boresight, 3);
  for (auto& s : surfaces) problem.AddParameterBlock(s.data(), 3);
  // Blocks of consecutive returns of one segment (observations are in time order).
  for (std::size_t i = 0; i < obs.size();) {
    std::size_t j = i + 1;
    while (j < obs.size() && j - i < static_cast<std::size_t>(per_block) && obs[j].segment == obs[i].segment) ++j;
    problem.AddResidualBlock(new ReturnsCost(&obs[i], &sqrt_w[i], static_cast<int>(j - i), &cache, &needed), nullptr,
                             boresight, surfaces[static_cast<std::size_t>(obs[i].segment)].data());
    i = j;
  }
  for (auto& s : surfaces) problem.AddResidualBlock(new TiltPrior(o.tilt_prior_sigma_rad), nullptr, s.data());
  auto* ordering = new ceres::ParameterBlockOrdering;
  for (auto& s : surfaces) ordering->AddElementToGroup(s.data(), 0);
  ordering->AddElementToGroup(boresight, 1);
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_SCHUR;
  so.linear_solver_ordering.reset(ordering);
  so.minimizer_type = ceres::TRUST_REGION;
  so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  so.num_threads = 1;
  so.max_num_iterations = 100;
  so.function_tolerance = 1e-12;
  so.gradient_tolerance = 1e-14;
  so.parameter_tolerance = 1e-12;
  so.logging_type = ceres::SILENT;
  out.build_s = seconds_since(t0);
  ceres::Solver::Summary summary;
  const auto t1 = Clock::now();
  ceres::Solve(so, &problem, &summary);
  out.solve_s = seconds_since(t1);
  out.iterations = static_cast<int>(summary.iterations.size()) - 1;
  out.residual_evaluations = summary.num_residual_evaluations;
  out.jacobian_evaluations = summary.num_jacobian_evaluations;
  out.converged = summary.termination_type == ceres::CONVERGENCE;
  for (int j = 0; j < 3; ++j) out.estimate[j] = boresight[j];
  return out;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<double> lengths;
  for (int i = 1; i < argc; ++i) lengths.push_back(std::atof(argv[i]));
  if (lengths.empty()) lengths = {12.0, 60.0, 200.0};
  std::printf("calmon batch against Ceres Solver %s on the same observations\nmachine: %s\n", CERES_VERSION_STRING,
              bench::machine_description().c_str());
  bench::print_host("before");
  std::printf("10 kHz production line, 1 m sea, POS AV-class INS; boresight roll, pitch and yaw, one surface per 10 s "
              "segment; same weights, tilt prior, outlier gate off; one thread; three runs each, in turn, medians.\n\n");
  std::printf("| returns | segments | calmon adjust s | passes | iterations | Ceres 1/block s | iterations | Ceres 64/block s "
              "| iterations | evaluations (residuals, Jacobians) | calmon / Ceres | calmon / Ceres 64 | max diff / sigma |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
  for (const double len : lengths) {
    sim::Scenario sc;
    sc.lines = {sim::production_line(0.0, len, 0.3)};
    sc.sea = sim::SeaState::wind_sea(1.0);
    sc.truth[index(Param::boresight_roll)] = 0.02 * kDeg;
    sc.truth[index(Param::boresight_pitch)] = -0.01 * kDeg;
    sc.truth[index(Param::boresight_yaw)] = 0.03 * kDeg;
    const sim::SimulatedSortie s = sim::simulate(sc);
    const Trajectory traj(s.ins, 50'000'000);
    const PreparedData prep = prepare_observations(traj, s.returns, PreparationOptions{});
    const PalmerScanner sensor(sc.nadir_angle_rad);
    AdjustmentOptions o;
    o.estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
    o.sigma_range_m = sc.sigma_range_m;
    o.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
    o.surface_roughness_m = std::max({sc.surface_white_noise_m, sc.sea.significant_height_m / 4.0, 0.01});
    o.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
    o.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
    o.gate_sigma = 1e9;  // off: Ceres has no gate
    // Ceres' weights and start surfaces: linearise_return at the start, each segment's mean height.
    std::vector<double> sqrt_w(prep.observations.size());
    std::vector<SurfaceSegment> start(static_cast<std::size_t>(prep.num_segments));
    {
      std::vector<double> sum(start.size(), 0.0), n(start.size(), 0.0);
      const Geolocator geo(sensor, o.initial);
      Condition c;
      for (const auto& ob : prep.observations) {
        geo.condition(ob, SurfaceSegment{}, ParamMask{}, c, false);
        sum[static_cast<std::size_t>(ob.segment)] += c.point_height_m;
        n[static_cast<std::size_t>(ob.segment)] += 1.0;
      }
      for (std::size_t k = 0; k < start.size(); ++k) start[k].height_m = n[k] > 0 ? sum[k] / n[k] : 0.0;
      const Selection sel = select(o.estimate, sensor);
      LinearisedReturn lr;
      for (std::size_t i = 0; i < prep.observations.size(); ++i) {
        const auto& ob = prep.observations[i];
        linearise_return(geo, ob, start[static_cast<std::size_t>(ob.segment)], sel, o, lr);
        sqrt_w[i] = std::sqrt(lr.weight);
      }
    }
    std::vector<double> t_calmon, t_c1, t_c64;
    AdjustmentResult r;
    CeresRun c1, c64;
    for (int rep = 0; rep < 3; ++rep) {
      const auto t0 = Clock::now();
      r = adjust(sensor, prep.observations, prep.num_segments, o);
      t_calmon.push_back(seconds_since(t0));
      c1 = run_ceres(sensor, prep.observations, sqrt_w, start, o, 1);
      t_c1.push_back(c1.solve_s);
      c64 = run_ceres(sensor, prep.observations, sqrt_w, start, o, 64);
      t_c64.push_back(c64.solve_s);
    }
    double diff = 0.0;
    for (int j = 0; j < 3; ++j) {
      diff = std::max({diff, std::abs(c1.estimate[j] - r.estimate[j]) / r.sigma_formal[j],
                       std::abs(c64.estimate[j] - r.estimate[j]) / r.sigma_formal[j]});
    }
    const double tc = median(t_calmon), t1 = median(t_c1), t64 = median(t_c64);
    std::printf("| %.2f M | %d | %.3f | %d | %d | %.3f | %d%s | %.3f | %d%s | %d, %d | %.2f | %.2f | %.1e |\n",
                static_cast<double>(prep.observations.size()) / 1e6, prep.num_segments, tc, r.passes, r.iterations, t1,
                c1.iterations, c1.converged ? "" : " (not converged)", t64, c64.iterations,
                c64.converged ? "" : " (not converged)", c64.residual_evaluations, c64.jacobian_evaluations, tc / t1,
                tc / t64, diff);
    std::fflush(stdout);
  }
  std::printf("\n(\"max diff / sigma\": the largest difference of the Ceres estimates from calmon's in calmon's formal sigma;\n"
              "the weights differ in that calmon re-linearises them at each iteration, Ceres keeps the start's.)\n");
  bench::print_host("after");
  return 0;
}
