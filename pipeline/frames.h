// Which frames a keyframes.jsonl line needs: what the pointcloud and encode stages build.
//
//   LASTCOT_ASSIGN_OR_RETURN(std::vector<int64_t> steps, NeededSteps(line, ep.num_steps()));
#pragma once

#include <cstdint>
#include <vector>

#include "pipeline/json_util.h"
#include "pipeline/status.h"

namespace lastcot {

// The slow steps of the line's samples and every future index >= 0 of them (valid futures and
// the repeated frames of repeat_last padding, which assemble references too; -1, zero padding,
// has no frame), sorted and unique. An index >= num_steps is an error (stale keyframes).
Result<std::vector<int64_t>> NeededSteps(const Json& keyframes_line, int64_t num_steps);

}  // namespace lastcot
