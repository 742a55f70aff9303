// Keyframes stage: for every ingested episode, the keyframes (with why each was chosen) and the
// samples: slow steps with the indices of their H future steps and a validity flag for each.
//
//   DIR/keyframes/keyframes.jsonl  one line per ingested episode, in ingest order:
//     {"id": ..., "num_steps": 70, "keyframes": [{"index": 69, "reasons": ["last"]}],
//      "samples": [{"slow_step": 0, "future": [69, 69, 69, 69], "valid": [true, false, ...]}],
//      "used_velocity_fallback": false}            or {"id": ..., "error": "..."}
//   DIR/keyframes/manifest.json    effective options, counts, failed episodes
// Options come from recipe["keyframes"] (see keyframes.h for each option and its default).
#pragma once

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunKeyframes(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
