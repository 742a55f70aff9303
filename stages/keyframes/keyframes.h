// Keyframe discovery and slow-step / future-step sampling: the pure algorithms of the keyframes
// stage (no workspace I/O here; the stage executable reads episodes and writes the results).
//
// What it computes, per episode:
// - keyframes: PerAct's `keypoint_discovery` (peract/peract helpers/demo_loading_utils.py),
//   reproduced exactly, or one of its known variants (see Policy);
// - samples: the slow steps a training sample is anchored at, each with `horizon` future steps
//   whose latents the model predicts (LaST0: H = 4). Futures are the next keyframes (keyframe
//   policies) or every `stride`-th frame (dense data, Policy::kStride).
//
// Usage:
//   keyframes::Options opt;                       // PerAct, H = 4, repeat-last padding
//   opt.policy = keyframes::Policy::kLift3d;      // what LaST0's released RLBench data used
//   Result<keyframes::EpisodeKeyframes> r = keyframes::ComputeEpisodeKeyframes(ep, opt);
//   if (!r.ok()) return r.status().WithContext("episode " + ep.id);
//   for (const keyframes::Sample& s : r->samples) { ... s.slow_step, s.future[k].index ... }
//
// All indices are 0-based step indices into the episode.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/episode.h"
#include "pipeline/status.h"

namespace lastcot::keyframes {

// How keyframes (and therefore future steps) are chosen.
enum class Policy {
  // PerAct's keypoint_discovery exactly, including its Python negative-index wrap: at i = 0 and
  // i = 1 the "gripper unchanged around i" test reads demo[i-1] / demo[i-2], which in Python are
  // the LAST frames of the episode. RVT and PerAct-derived code behave like this.
  kPerAct,
  // Same, but those indices are clamped to 0 (3D Diffuser Actor, utils/utils_with_rlbench.py).
  // Differs from kPerAct only in whether a stop is detected at frames 0..2 (frame 0 is never a
  // keyframe, but a stop there arms the stop buffer).
  kPerActClamped,
  // LIFT3D's RLBench fork (LIFT3D/third_party/RLBench/rlbench/demo.py), which LaST0's released
  // RLBench data used: PerAct (with the wrap) plus, whenever a keyframe is appended that is within
  // `lift3d_min_gap` steps of the previous keyframe (index difference <= gap), the previous one is
  // dropped (the later one is kept). Then PerAct's post-pass, which is a no-op here because
  // adjacent keyframes were already merged. LIFT3D runs its check on every iteration rather than
  // on append; the results are identical (the gap invariant holds between appends).
  kLift3d,
  // No keyframes: every frame is a slow step and its futures are slow + stride * k, k = 1..H
  // (LaST0 on LIBERO: stride 8). Needs neither gripper nor velocities.
  kStride,
};

// Why a frame was chosen as a keyframe. A frame may have several reasons: Keyframe::reasons is a
// bitmask of these values.
enum class Reason : uint32_t {
  kGripperChange = 1u << 0,  // gripper_open[i] != gripper_open[i-1] (exact comparison)
  kStopped = 1u << 1,        // arm stopped (PerAct's _is_stopped; see Options)
  kLast = 1u << 2,           // last frame of the episode
};

// What to do when fewer than `horizon` future steps remain after a slow step.
enum class FuturePadding {
  // Repeat the last valid future step, marked valid = false. A slow step with no future left at
  // all (e.g. the last frame under SlowSteps::kAllFrames, or a stride slow step within `stride`
  // of the end) repeats the episode's last frame (index num_steps - 1), valid = false.
  kRepeatLast,
  // Drop every sample with fewer than `horizon` valid future steps (an episode may end up with no
  // samples at all; that is not an error).
  kDrop,
  // Pad with index -1, valid = false: the consumer writes a zero target there. This is what
  // LaST0's released code does (black image, zero cloud, zero state past the end).
  kZeros,
};

// Which frames become slow steps (sample anchors).
enum class SlowSteps {
  // Keyframe policies: frame 0 plus every keyframe but the last (same as kKeyframes).
  // kStride: every frame (same as kAllFrames).
  kDefault,
  // Every frame. With a keyframe policy its futures are the next `horizon` keyframes after it.
  kAllFrames,
  // Frame 0 plus every keyframe but the last. Invalid with Policy::kStride (no keyframes).
  kKeyframes,
};

const char* PolicyName(Policy p);              // "peract", "peract_clamped", "lift3d", "stride"
const char* FuturePaddingName(FuturePadding p);  // "repeat_last", "drop", "zeros"
const char* SlowStepsName(SlowSteps s);        // "default", "all_frames", "keyframes"
const char* ReasonName(Reason r);              // "gripper_change", "stopped", "last"
Result<Policy> ParsePolicy(const std::string& name);
Result<FuturePadding> ParseFuturePadding(const std::string& name);
Result<SlowSteps> ParseSlowSteps(const std::string& name);

struct Options {
  // Keyframe heuristic; see Policy. Default kPerAct (the reference everyone compares with).
  // Use kLift3d to reproduce LaST0's released RLBench data, kStride for dense data (LIBERO,
  // Open-X) where there are no meaningful keyframes.
  Policy policy = Policy::kPerAct;

  // "Stopped" needs every joint velocity |v| <= this (np.allclose(v, 0, atol), rtol irrelevant at
  // 0). Unit: the source's joint velocity unit (rad/s for RLBench). Default 0.1 = PerAct's
  // stopping_delta. Change only to study sensitivity; the published pipelines all use 0.1.
  double stopped_velocity_atol = 0.1;

  // After a stop is detected the stop buffer is set to this value; it counts down by 1 per frame
  // and the next stop can only be detected once it is <= 0, i.e. `stopped_buffer` frames later.
  // Unit: frames. Default 4 (PerAct's hard-coded value). >= 0.
  int stopped_buffer = 4;

  // kLift3d only: a new keyframe whose index minus the previous keyframe's index is <= this
  // replaces the previous one. Unit: frames. Default 5 (LIFT3D's STOP_BUFFER_SIZE + 1). >= 1.
  int lift3d_min_gap = 5;

  // kStride only: distance between a slow step and its futures, and between futures. Unit: frames.
  // Default 8 (LaST0's LATENT_STRIDE on LIBERO). Scale with the control rate of the source.
  int stride = 8;

  // Number of future steps per sample (LaST0: FUTURE_STEPS = 4). 1..10000.
  int horizon = 4;

  // See FuturePadding. Default kRepeatLast; kZeros matches LaST0's released code.
  FuturePadding padding = FuturePadding::kRepeatLast;

  // See SlowSteps. Default kDefault.
  SlowSteps slow_steps = SlowSteps::kDefault;

  // Fallback for sources without joint velocities (most Open-X datasets, LIBERO without
  // joint_states): "stopped" is decided from the end-effector speed computed from consecutive
  // states, speed[i] = || gradient(state[:, ee_position_dims])[i] ||_2 with numpy.gradient's
  // convention: central difference (p[i+1] - p[i-1]) / 2 inside, one-sided p[1]-p[0] and
  // p[n-1]-p[n-2] at the ends, 0 for a one-frame episode. The arm counts as stopped at i when
  // speed[i] <= ee_speed_threshold; everything else (buffer, gripper test) is unchanged.
  //
  // Columns of Episode::state holding the end-effector position (indices, >= 0, distinct).
  // Default {0, 1, 2} (x, y, z first, as the readers emit them). Change when the state is laid
  // out differently; the dims must exist in the state at run time.
  std::vector<int> ee_position_dims = {0, 1, 2};
  // Unit: state units (metres for every reader here) PER STEP, not per second. Default 0.0025
  // (2.5 mm/step = 5 cm/s at RLBench/LIBERO's 20 Hz, roughly what |joint vel| <= 0.1 rad/s means
  // at the end effector). For a source at R Hz, keep the same physical speed with
  // 0.05 / R (Bridge, 5 Hz: 0.01; 10 Hz: 0.005).
  double ee_speed_threshold = 0.0025;

  // Keyframe policies need Episode::gripper_open. When it is empty: false (default) -> NotFound
  // error; true -> the gripper is treated as constant (keyframes then come only from stops and
  // the last frame). Set true only for sources known to have no gripper (or a fixed one).
  bool allow_missing_gripper = false;

  // Checks every field; the message names the field and the bad value.
  Status Validate() const;
  // All fields, enums by name (the names above). FromJson(ToJson()) gives the same Options.
  nlohmann::json ToJson() const;
  // Missing keys keep their defaults; unknown keys, wrong types and bad enum names are errors
  // naming the key; the result is validated.
  static Result<Options> FromJson(const nlohmann::json& j);
};

struct Keyframe {
  int64_t index = 0;     // step index
  uint32_t reasons = 0;  // bitmask of Reason
  bool has(Reason r) const { return (reasons & static_cast<uint32_t>(r)) != 0; }
};

// "gripper_change|last"-style rendering of a reasons bitmask (empty string for 0).
std::string ReasonsToString(uint32_t reasons);

struct FutureStep {
  int64_t index = -1;  // frame used as the target; -1 for FuturePadding::kZeros padding
  bool valid = false;  // false when padded (a repeat or a zero)
};

struct Sample {
  int64_t slow_step = 0;
  std::vector<FutureStep> future;  // size() == Options::horizon
};

struct EpisodeKeyframes {
  std::vector<Keyframe> keyframes;  // increasing indices; empty for kStride and 1-step episodes
  std::vector<Sample> samples;      // increasing slow_step
  bool used_velocity_fallback = false;  // true when "stopped" came from the EE-speed fallback
};

// {"keyframes": [{"index", "reasons": [names]}], "samples": [{"slow_step", "future": [indices],
//  "valid": [bools]}], "used_velocity_fallback": bool}
nlohmann::json ToJson(const EpisodeKeyframes& k);

// Keyframes of one sequence under a keyframe policy (kPerAct, kPerActClamped, kLift3d).
// gripper_open: one value per step, compared EXACTLY (as PerAct compares obs.gripper_open), so
//   pass the source's values unthresholded; its size is the number of steps.
// joint_velocities: rows = steps; when empty, the EE-speed fallback on `state` is used (see
//   Options) and *used_fallback (if non-null) is set to true.
// Non-finite velocities count as "not small" (numpy semantics); ComputeEpisodeKeyframes rejects
// them before calling this.
// Errors: no steps, row-count mismatch, neither velocities nor state, EE dims outside the state,
// invalid options, Policy::kStride.
Result<std::vector<Keyframe>> DiscoverKeyframes(const std::vector<double>& gripper_open,
                                                const NamedMatrix& joint_velocities,
                                                const NamedMatrix& state, const Options& opt,
                                                bool* used_fallback = nullptr);

// Slow steps and their futures given the keyframes (ignored for kStride) of an episode of
// `num_steps` steps. Pure function of its inputs.
std::vector<Sample> MakeSamples(int64_t num_steps, const std::vector<Keyframe>& keyframes,
                                const Options& opt);

// Everything for one episode. Number of steps = ep.num_steps() (timestamps_s.size()).
// Errors (caller adds the episode id as context): invalid options; no steps; gripper_open missing
// under a keyframe policy (unless allow_missing_gripper) or of the wrong length or not finite;
// joint_velocities with the wrong row count or non-finite; fallback needed but state missing,
// of the wrong row count, lacking an EE dim, or non-finite there.
Result<EpisodeKeyframes> ComputeEpisodeKeyframes(const Episode& ep, const Options& opt);

}  // namespace lastcot::keyframes
