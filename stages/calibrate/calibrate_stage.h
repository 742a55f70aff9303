// The calibrate stage (lastcot-calibrate): every camera with depth registered to the robot from
// the robot itself (calibrate.h). Runs when the recipe has a `calibrate:` section, after ingest;
// pointcloud then uses the refined extrinsic of every camera whose verdict is ok.
//
// Outputs in DIR/calibrate/: calibrate.jsonl (one line per ingested episode, in ingest order:
// {"id", "cameras": [per camera: verdict, reasons, prior, world_from_camera, change_mm/deg,
// rms_mm, inlier_fraction, robot_points, covariance, ...]}, or {"id", "error"}), failed.jsonl,
// previews/<episode>__<camera>.png (the posed robot before (red) and after (green)) for the first
// `previews` episodes, and manifest.json with the counts per verdict.
#pragma once

#include <optional>

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunCalibrate(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
