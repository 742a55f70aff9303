// Time offset between two streams of one episode (e.g. proprioception and a camera), from how much
// each says the robot moves: the lag that best lines up two motion-magnitude signals (the
// estimator of ethz-asl hand_eye_calibration's time_alignment.py; docs: geometry-notes.md).
//
// EstimateLag: both signals are resampled (linear interpolation) onto a uniform grid at
// `resample_hz` starting at times_s[0]; for every whole-sample lag l in [-L, L], L =
// floor(max_lag_s * resample_hz), the Pearson correlation of delayed[k] with reference[k - l] over
// the samples where both exist (each overlap z-scored on its own, so the shorter overlaps of long
// lags are not penalised); the best lag is refined by a parabola through the correlations at
// l - 1, l, l + 1 (sub-sample precision; the tests recover lags to within 0.1 of the native sample
// period for smooth motion at 10-30 Hz).
//
// Sign: a positive lag means `delayed` is `reference` shifted later in time,
// delayed(t) ~ reference(t - lag_s). With reference = joint speed and delayed = camera motion
// energy, a positive lag says the camera's timestamps are late by lag_s: subtract it from them.
//
// Errors (InvalidArgument for bad arguments, InvalidData for signals that cannot give a lag):
// sizes differ; fewer than 2 L + 4 resampled samples (the largest lag would overlap less than half
// the signal); times not finite and strictly increasing; a non-finite value (naming the signal and
// sample); max_lag_s or resample_hz not > 0; a signal (almost) constant over the episode, i.e. no
// motion, so no lag is defined; the peak on the edge of [-max_lag_s, max_lag_s] (the lag may lie
// outside: raise max_lag_s).
//
// Usage:
//   std::vector<double> joint = JointSpeed(times, q);            // per step
//   std::vector<double> image = DepthMotionEnergy(depth_frames);  // per step, same times
//   LASTCOT_ASSIGN_OR_RETURN(LagEstimate lag, EstimateLag(times, joint, image, 0.3, 100));
#pragma once

#include <span>
#include <vector>

#include "pipeline/status.h"

namespace lastcot::calibrate {

struct LagEstimate {
  double lag_s = 0;             // seconds; see the sign convention above
  double peak_correlation = 0;  // Pearson correlation at the best whole-sample lag, in [-1, 1]
  int samples = 0;              // resampled samples per signal
};

Result<LagEstimate> EstimateLag(std::span<const double> times_s, std::span<const double> reference,
                                std::span<const double> delayed, double max_lag_s,
                                double resample_hz);

// Joint speed per step: |q[t] - q[t-1]| / (times_s[t] - times_s[t-1]) (Euclidean norm over the
// joints, rad/s or m/s), and for t = 0 the value of t = 1. Each difference is attached to its later
// sample, as in DepthMotionEnergy, so both carry the same half-step shift and it cancels in the
// lag. Returns an empty vector when fewer than 2 steps, times_s and q differ in length, or rows of
// q differ in length; times that do not increase give inf/NaN, which EstimateLag rejects.
std::vector<double> JointSpeed(std::span<const double> times_s,
                               const std::vector<std::vector<double>>& q);

// Image motion energy per step: the mean |I[t] - I[t-1]| (metres) over the pixels valid in both
// frames (valid = finite and > 0; 0 marks an invalid pixel), and for t = 0 the value of t = 1. NaN
// for a pair of frames without a common valid pixel (EstimateLag then fails naming the sample).
// Returns an empty vector when fewer than 2 frames or the frames differ in size.
std::vector<double> DepthMotionEnergy(const std::vector<std::span<const float>>& depth_frames);

}  // namespace lastcot::calibrate
