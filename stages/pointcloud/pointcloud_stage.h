// Pointcloud stage: for every ingested episode, a cleaned, coloured world-frame point cloud of
// each selected frame, sampled by FPS to exactly N points with a validity mask.
//
// Reads DIR/ingest (episodes with depth and colour) and, with frames: keyframes (the default),
// DIR/keyframes/keyframes.jsonl: the frames built are the slow steps and every future index >= 0
// of their samples (valid futures, and the repeated frames of repeat_last padding, which assemble
// references too; -1 zero padding has no frame). With frames: all, only ingest is read.
//
//   DIR/pointcloud/clouds-NNNNN.tfrecord  one pb::pointcloud::EpisodeClouds per ingested episode,
//                                         in ingest order (pipeline/cloud.proto; failed episodes carry
//                                         `error` and no frames)
//   DIR/pointcloud/failed.jsonl           {"id", "error"} per failed episode
//   DIR/pointcloud/inspect/<NNNNN_id>/<step:06d>.ply|.pcd|.png   (inspect options only)
//   DIR/pointcloud/manifest.json          effective options, shards, counts per cleaning step,
//                                         invalid frames by reason, warnings, failed episodes
// Options: recipe["pointcloud"] (options.h).
#pragma once

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunPointcloud(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
