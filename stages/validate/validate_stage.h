// Validate stage: data-quality checks over the canonical episodes (and their keyframes), before
// anyone spends GPU hours on the data. Runs after ingest and keyframes (lastcot-run runs it when
// the recipe has a `validate:` section) and writes:
//
//   DIR/validate/findings.jsonl    every finding: {"episode", "ordinal", "check", "severity",
//                                  "step" (-1 = whole episode), "camera", "value", "message"}
//   DIR/validate/report.json       summary, per-check counts and worst findings, quarantine, gate,
//                                  histograms of every state/action dimension (q01/q99 marked),
//                                  episode sections (traces, keyframes, thumbnails), stride /
//                                  keyframe diagnostics of the states
//   DIR/validate/report.html       the same as one self-contained HTML page (no network)
//   DIR/validate/quarantine.json   {"enabled", "episodes": [{"id", "ordinal", "reasons"}]}: the
//                                  episodes with error findings; with `validate.quarantine: true`
//                                  the assemble stage leaves them out and lists them
//   DIR/validate/manifest.json
//
// The checks and their thresholds are in checks.h (ValidateOptions). Exit status: 0, 1 when
// episodes could not be read, 3 when the gate fails (`validate.gate.max_errors` error findings or
// `max_error_fraction` of episodes with errors exceeded); lastcot-run then stops before the stages
// after it (pointcloud, encode, tokenize, assemble). Memory: one episode per worker plus the report's bounded parts (the worst
// `report.episodes` episodes, exact quantiles with spilling, the diagnostics' covariance).
#pragma once

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunValidate(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
