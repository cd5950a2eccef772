// The multibeam echosounder in the batch adjustment: the seed's proof of concept (section IV.A)
// beside the paper's sigma, the honesty of sigma over seeds, convergence from large and small
// misalignments, refraction (a layered column, the same times read as a uniform one, and a 2 m/s
// error of the surface sound speed: the "smile"), and production transects.
#include "calmon/adjustment.hpp"
#include "calmon/simulator.hpp"
#include "calmon/sound_speed.hpp"
#include "machine.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numbers>
#include <string>

using namespace calmon;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
const ParamMask kBoresight = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});

AdjustmentOptions options(const sim::Scenario& sc) {
  AdjustmentOptions o;
  o.estimate = kBoresight;
  o.sigma_range_m = sc.sigma_range_m;
  o.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  o.surface_roughness_m = sc.surface_white_noise_m;
  o.initial = sc.truth;
  for (int i = 0; i < 3; ++i) o.initial[i] = 0.0;
  return o;
}

// Uniform column (ranges), or travel times refracted through svp (two rounds).
AdjustmentResult calibrate(const sim::Scenario& sc, const sim::SimulatedSortie& s, const SoundSpeedProfile* svp,
                           const ParamVector* start = nullptr, double steering_error_mps = 0.0) {
  const Trajectory traj(s.ins, 50'000'000);
  AdjustmentOptions o = options(sc);
  if (start != nullptr) o.initial = *start;
  const MultibeamFan fan;
  if (svp == nullptr) return calibrate_batch(fan, traj, s.returns, PreparationOptions{}, o);
  return calibrate_refracted(fan, traj, s.returns, s.twtt_s, *svp, sc.sonar.draft_m, PreparationOptions{}, o,
                             steering_error_mps);
}

void row(const char* label, const sim::Scenario& sc, const AdjustmentResult& r) {
  std::printf("| %-52s | %-6s |", label, std::string(to_string(r.status)).c_str());
  for (int i = 0; i < 3; ++i) {
    const Param p = param_at(i);
    std::printf(" %+8.4f (%.4f)%s |", (r.estimate[i] - sc.truth[i]) / kDeg, r.sigma[i] / kDeg, r.observable(p) ? " " : "*");
  }
  std::printf(" %6.3f |\n", r.sigma0_squared);
}

}  // namespace

int main(int argc, char** argv) {
  int seeds = 100;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") seeds = 20;
    else if (a == "--seeds" && i + 1 < argc) seeds = std::max(2, std::atoi(argv[++i]));
    else {
      std::fprintf(stderr, "usage: bench_multibeam [--quick] [--seeds N]\n");
      return 2;
    }
  }
  std::printf("calmon multibeam benchmark\nmachine: %s\n\n", bench::machine_description().c_str());
  std::printf("Noise: POS MV-class INS as white noise at 100 Hz (roll/pitch 0.01 deg, heading 0.02 deg, position\n"
              "0.05 m), range 0.05 m, beam angle 0.02 deg, seafloor 0.05 m; 101 beams over +-60 deg, 50 m of water.\n"
              "Cells: estimate - truth (honest sigma), degrees; * = reported unobservable.\n\n");
  std::printf("| %-52s | status | roll               | pitch              | yaw                | sigma0^2 |\n"
              "|%s|--------|--------------------|--------------------|--------------------|--------|\n",
              "case", std::string(54, '-').c_str());
  const sim::Scenario seed = sim::seed_multibeam();
  const sim::SimulatedSortie s = sim::simulate(seed);
  row("seed IV.A: 60 s, 5/10/15 deg, 1 Hz (paper 0.02/0.04/0.05)", seed, calibrate(seed, s, nullptr));
  sim::Scenario small = seed;
  for (int i = 0; i < 3; ++i) small.truth[i] = (i == 0 ? 0.3 : i == 1 ? -0.2 : 0.4) * kDeg;
  const sim::SimulatedSortie ss = sim::simulate(small);
  row("the same, misalignment 0.3/-0.2/0.4 deg", small, calibrate(small, ss, nullptr));
  const sim::Scenario svp_sc = sim::multibeam_svp();
  const sim::SimulatedSortie sv = sim::simulate(svp_sc);
  const SoundSpeedProfile svp(svp_sc.sonar.svp);
  row("layered column (1520 -> 1486 m/s), twtt refracted", svp_sc, calibrate(svp_sc, sv, &svp));
  const SoundSpeedProfile uniform = SoundSpeedProfile::uniform(1500.0);
  row("the same twtt as a uniform 1500 m/s column", svp_sc, calibrate(svp_sc, sv, &uniform));
  std::vector<SoundSpeedSample> wrong = svp_sc.sonar.svp;
  wrong[0].speed_mps += 2.0;
  wrong[1].speed_mps += 2.0;
  const SoundSpeedProfile surface_error(wrong);
  row("surface sound speed 2 m/s too fast (top 8 m)", svp_sc, calibrate(svp_sc, sv, &surface_error));
  // The sonar steered with a probe reading 2 m/s too fast: every beam left steeper than reported.
  sim::SimulatedSortie steered = sv;
  const double c = svp.speed_at(svp_sc.sonar.draft_m);
  for (auto& b : steered.returns) b.scan_angle_rad = std::asin(std::sin(b.scan_angle_rad) * (c + 2.0) / c);
  row("beams steered with a 2 m/s too fast probe, as reported", svp_sc, calibrate(svp_sc, steered, &svp));
  row("the same, steering_sound_speed_error_mps = 2", svp_sc, calibrate(svp_sc, steered, &svp, nullptr, 2.0));
  const Trajectory svp_traj(steered.ins, 50'000'000);
  const SteeringFit fit = fit_steering_error(MultibeamFan(), svp_traj, steered.returns, steered.twtt_s, svp,
                                             svp_sc.sonar.draft_m, PreparationOptions{}, options(svp_sc));
  char label[96];
  std::snprintf(label, sizeof label, "the same, --fit-sound-speed: %+.3f (%.3f) m/s", fit.error_mps, fit.sigma_mps);
  row(label, svp_sc, fit.result);
  std::vector<SoundSpeedSample> all = svp_sc.sonar.svp;
  for (auto& x : all) x.speed_mps += 2.0;
  const SoundSpeedProfile all_error(all);
  row("whole profile 2 m/s too fast", svp_sc, calibrate(svp_sc, sv, &all_error));
  const sim::Scenario tr = sim::multibeam_transects();
  const sim::SimulatedSortie ts = sim::simulate(tr);
  row("transects: 2 x 300 s, small motion, 5 Hz", tr, calibrate(tr, ts, nullptr));

  std::printf("\nSigma honesty over %d seeds (seed IV.A case): RMS of estimate - truth / mean sigma, honest and formal\n", seeds);
  double sum2[3] = {0, 0, 0}, sig[3] = {0, 0, 0}, formal[3] = {0, 0, 0};
  for (int k = 1; k <= seeds; ++k) {
    sim::Scenario sc = sim::seed_multibeam();
    sc.seed = static_cast<std::uint64_t>(2000 + k);
    const sim::SimulatedSortie sk = sim::simulate(sc);
    const AdjustmentResult r = calibrate(sc, sk, nullptr);
    for (int i = 0; i < 3; ++i) {
      const double e = r.estimate[i] - sc.truth[i];
      sum2[i] += e * e;
      sig[i] += r.sigma[i] / seeds;
      formal[i] += r.sigma_formal[i] / seeds;
    }
  }
  for (int i = 0; i < 3; ++i) {
    const double rms = std::sqrt(sum2[i] / seeds);
    std::printf("  %-16s RMS %.4f deg, sigma %.4f (formal %.4f): %.2f / %.2f\n", std::string(name(param_at(i))).c_str(),
                rms / kDeg, sig[i] / kDeg, formal[i] / kDeg, rms / sig[i], rms / formal[i]);
  }

  // The steering fit over seeds: a 2 m/s steering error in the layered case each time.
  const int fit_seeds = std::max(4, seeds / 5);
  std::printf("\nSteering sound-speed fit over %d seeds (layered case, beams steered 2 m/s too fast): RMS / mean sigma\n",
              fit_seeds);
  double e2 = 0.0, esig = 0.0, ebias = 0.0, r2[3] = {0, 0, 0}, rsig[3] = {0, 0, 0};
  int adjustments = 0;
  for (int k = 1; k <= fit_seeds; ++k) {
    sim::Scenario sc = sim::multibeam_svp();
    sc.seed = static_cast<std::uint64_t>(3000 + k);
    sim::SimulatedSortie sk = sim::simulate(sc);
    const SoundSpeedProfile prof(sc.sonar.svp);
    const double ck = prof.speed_at(sc.sonar.draft_m);
    for (auto& b : sk.returns) b.scan_angle_rad = std::asin(std::sin(b.scan_angle_rad) * (ck + 2.0) / ck);
    const Trajectory tk(sk.ins, 50'000'000);
    const SteeringFit f =
        fit_steering_error(MultibeamFan(), tk, sk.returns, sk.twtt_s, prof, sc.sonar.draft_m, PreparationOptions{}, options(sc));
    e2 += (f.error_mps - 2.0) * (f.error_mps - 2.0);
    ebias += (f.error_mps - 2.0) / fit_seeds;
    esig += f.sigma_mps / fit_seeds;
    adjustments += f.adjustments;
    for (int i = 0; i < 3; ++i) {
      const double e = f.result.estimate[i] - sc.truth[i];
      r2[i] += e * e;
      rsig[i] += f.result.sigma[i] / fit_seeds;
    }
  }
  std::printf("  steering error   RMS %.3f m/s, mean bias %+.3f, sigma %.3f: %.2f (%d adjustments per fit)\n",
              std::sqrt(e2 / fit_seeds), ebias, esig, std::sqrt(e2 / fit_seeds) / esig, adjustments / fit_seeds);
  for (int i = 0; i < 3; ++i) {
    const double rms = std::sqrt(r2[i] / fit_seeds);
    std::printf("  %-16s RMS %.4f deg, sigma %.4f: %.2f\n", std::string(name(param_at(i))).c_str(), rms / kDeg,
                rsig[i] / kDeg, rms / rsig[i]);
  }
  return 0;
}
