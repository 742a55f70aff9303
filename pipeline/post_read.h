// Episode fix-ups that ingest applies to every reader's episodes, between the reader's Decode()
// and the final Episode::Validate() (recipe section `ingest`, see stages/ingest/ingest_stage.h):
//
//   drop_trailing_nonfinite  drop the trailing steps with a non-finite value (RoboHive traces log
//                            NaN as the last action of every trial);
//   derive_actions           7-DoF delta actions from an end-effector pose in the state, for
//                            sources that record poses but no actions (VR teleoperation).
//
// They live here, not in each reader, so that every format gets them with one definition; readers
// check their episodes' structure (Episode::ValidateStructure) and leave the values to the final
// Validate(), which runs after these steps.
//
// Usage:
//   PostReadOptions o;  // IngestOptions::post_read, from recipe["ingest"]
//   o.drop_trailing_nonfinite = true;
//   LASTCOT_ASSIGN_OR_RETURN(int64_t dropped, ApplyPostRead(o, &episode));  // validated
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/json_util.h"
#include "pipeline/status.h"

namespace lastcot {

// Actions derived from the state, LaST0's 7-DoF end-effector delta (for one arm):
//   action[t] = [dx, dy, dz, droll, dpitch, dyaw, gripper] from pose[t] to pose[t + 1], where
//   - pose[t] is the state's `position` columns (metres) and `rotation` columns (Euler xyz, or a
//     quaternion in the order `rotation_format` says);
//   - (dx, dy, dz) = p[t+1] - p[t] (delta_frame base, default) or R[t]^T (p[t+1] - p[t]) (tool);
//   - (droll, dpitch, dyaw): the relative rotation R[t+1] R[t]^T (base) or R[t]^T R[t+1] (tool)
//     as extrinsic x-y-z Euler angles (pipeline/geometry.h, scipy's as_euler("xyz")), in
//     [-pi, pi]: a signed small angle, not wrapped to [0, 2 pi) as the Euler *state* is, since a
//     turn of -0.01 rad would otherwise read 6.27. rotation: next_absolute instead gives the next
//     step's absolute Euler angles wrapped to [0, 2 pi), as the RLBench reader's LaST0 action does;
//   - gripper = the `gripper` state column at t + 1 (the gripper's target), in an action column
//     of the same name, omitted when `gripper` is "";
//   - the last step: zero motion (relative) or its own angles (next_absolute), its own gripper.
// This is the computation the teleop reader's kinematics option uses (ComputeEePoseDelta).
struct DeriveActionsOptions {
  // State column prefix: position defaults to <prefix>_x, _y, _z and rotation to
  // <prefix>_euler_x, _euler_y, _euler_z (the names a state entry with `pose:` produces); "" =
  // x, y, z, euler_x, ... (the RLBench reader's names). Ignored for lists given explicitly.
  std::string prefix;
  std::vector<std::string> position;  // 3 state column names; default from prefix
  std::vector<std::string> rotation;  // 3 (euler_xyz) or 4 (quaternion) names; default from prefix
  // euler_xyz (default; any range, e.g. LaST0's [0, 2 pi)) | quat_xyzw | quat_wxyz (the order of
  // the `rotation` columns).
  std::string rotation_format = "euler_xyz";
  // State column with the gripper (kept as stored, e.g. 1 = open); "" (default) = no gripper
  // dimension: 6-d actions.
  std::string gripper;
  std::string delta_frame = "base";  // base | tool, see above
  std::string rotation_action = "relative";  // relative | next_absolute, see above

  static Result<DeriveActionsOptions> FromJson(const Json& j, const std::string& where);
  Json ToJson() const;
};

struct PostReadOptions {
  // Drop the steps at the end of an episode that have a non-finite value (NaN, inf) in state,
  // action, joint_velocities or gripper_open; a non-finite value before them stays an error.
  // Default false: such an episode fails, naming this option. Change it for sources that log a
  // placeholder after the last real step (RoboHive). Counted in the ingest manifest's
  // counts.post_read.
  bool drop_trailing_nonfinite = false;
  // Default null: actions as the reader gives them. Set for sources without actions; an episode
  // that already has actions is an error (set the reader's action to "").
  std::optional<DeriveActionsOptions> derive_actions;
};

// The number of steps at the end of `ep` that each have a non-finite value (see
// PostReadOptions::drop_trailing_nonfinite), and the first step with one (-1 when none).
struct NonFiniteSteps {
  int64_t trailing = 0;
  int64_t first = -1;
};
NonFiniteSteps FindNonFiniteSteps(const Episode& ep);

// Keeps the first `steps` steps of every per-step array (state, action, timestamps, cameras...).
void TruncateEpisode(Episode* ep, int64_t steps);

// Replaces ep->action by the derived actions; errors name the option and the missing column.
Status DeriveActions(const DeriveActionsOptions& o, Episode* ep);

// Drops the trailing non-finite steps; returns how many. An episode whose every step is
// non-finite is an error.
Result<int64_t> DropTrailingNonFinite(Episode* ep);

// What ingest does with a decoded episode: ValidateStructure(), DropTrailingNonFinite (when
// enabled), Validate() (a failure caused only by trailing steps names drop_trailing_nonfinite as
// the remedy), DeriveActions (when set), Validate(). Returns the number of steps dropped.
Result<int64_t> ApplyPostRead(const PostReadOptions& o, Episode* ep);

}  // namespace lastcot
