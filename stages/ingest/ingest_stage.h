// Ingest stage: reads a source dataset through its registered reader into canonical episodes,
// stored in the workspace as immutable shards plus a manifest.
//
//   DIR/ingest/episodes-NNNNN.tfrecord  full episodes (pb::Episode per record)
//   DIR/ingest/lowdim-NNNNN.tfrecord    the same without colour/depth bytes, for light stages
//   DIR/ingest/episodes.jsonl           one line per episode: id, shard, index, steps, sha256
//   DIR/ingest/failed.jsonl             one line per failed episode: id, source, error
//   DIR/ingest/manifest.json            options, input files, shards, counts, schema
//
// Usage:
//   IngestOptions o;  // from recipe["ingest"]
//   Result<StageOutcome> r = RunIngest(common, recipe, "/data/bridge/1.0.0");
#pragma once

#include <string>
#include <vector>

#include "pipeline/json_util.h"
#include "pipeline/post_read.h"
#include "pipeline/stage.h"

namespace lastcot {

struct IngestOptions {
  // Episodes per workspace shard. Smaller shards parallelise later stages better across
  // machines; larger ones mean fewer files. 256 Bridge episodes are ~35 MB.
  int64_t episodes_per_shard = 256;
  // A new shard starts before a shard would exceed this many bytes (an episode is never split).
  int64_t shard_max_bytes = int64_t{1} << 30;
  // Fix-ups applied to every reader's episodes before they are validated and stored
  // (pipeline/post_read.h has the exact definitions):
  //   drop_trailing_nonfinite: false (default) | true. Drop the trailing steps that have a NaN or
  //     inf in state, action, joint_velocities or gripper_open (RoboHive traces log NaN as the
  //     last action of every trial). A non-finite value before them still fails the episode.
  //     counts.post_read in the manifest gives trailing_nonfinite_steps_dropped and
  //     episodes_with_trailing_nonfinite_dropped.
  //   derive_actions: null (default) | true | {prefix, position, rotation, rotation_format,
  //     gripper, delta_frame, rotation_action}. LaST0's 7-DoF end-effector delta actions from a
  //     pose in the state, for sources that store poses but no actions (VR teleoperation):
  //     [dx, dy, dz] = next position - position (base frame), [droll, dpitch, dyaw] = the relative
  //     rotation R[t+1] R[t]^T as extrinsic x-y-z Euler angles in [-pi, pi], gripper = the next
  //     step's gripper state column; the last step does not move. Columns default to
  //     <prefix>_x/_y/_z and <prefix>_euler_x/_y/_z, the names of a state entry with `pose:`.
  PostReadOptions post_read;

  Status Validate() const;
  Json ToJson() const;
  static Result<IngestOptions> FromJson(const Json& j);
};

// `input` overrides recipe["input"]["path"]. The recipe's "input" section names the format
// ("format", or sniffed) and carries the reader's options.
Result<StageOutcome> RunIngest(const CommonOptions& common, const Json& recipe,
                               const std::string& input);

// The fingerprint of the reader's input files: input_files = [{file (relative to input), bytes}],
// stamp = [[path, bytes, mtime s, mtime ns]]. Readers list only files that exist, so a listed file
// that cannot be stat'ed now has vanished since the listing: NotFound "input file ... vanished".
Status StatInputFiles(const std::vector<std::string>& files, const std::string& input,
                      Json* input_files, Json* stamp);

}  // namespace lastcot
