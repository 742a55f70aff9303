// Per-episode JSON lines written beside a stage's records (keyframes.jsonl, latents.jsonl: one
// line per ingested episode, in ingest order), and which frames a keyframes line needs: what the
// pointcloud and encode stages build.
//
//   LASTCOT_ASSIGN_OR_RETURN(JsonLines kf, JsonLines::Open(dir + "/keyframes.jsonl",
//                                                          "lastcot-keyframes"));
//   LASTCOT_ASSIGN_OR_RETURN(Json line, kf.Next());
//   LASTCOT_ASSIGN_OR_RETURN(std::vector<int64_t> steps, NeededSteps(line, ep.num_steps()));
#pragma once

#include <cstdint>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "pipeline/json_util.h"
#include "pipeline/status.h"

namespace lastcot {

class JsonLines {
 public:
  // `producer` is the executable that writes the file, named in errors ("lastcot-keyframes").
  // NotFound when the file is missing.
  static Result<JsonLines> Open(const std::string& path, const std::string& producer);
  // The next line, parsed. InvalidData naming the file (and line) when it has fewer lines than
  // the ingest output has episodes or a line is not JSON: the file is stale, re-run `producer`.
  Result<Json> Next();

 private:
  std::unique_ptr<std::ifstream> in_;
  std::string path_, producer_;
  int64_t line_ = 0;
};

// The slow steps of the line's samples and every future index >= 0 of them (valid futures and
// the repeated frames of repeat_last padding, which assemble references too; -1, zero padding,
// has no frame), sorted and unique. An index >= num_steps is an error (stale keyframes).
Result<std::vector<int64_t>> NeededSteps(const Json& keyframes_line, int64_t num_steps);

}  // namespace lastcot
