// Conversion between the canonical Episode and its on-disk protobuf (pipeline/episode.proto).
#pragma once

#include <string>

#include "pipeline/episode.h"
#include "pipeline/episode.pb.h"
#include "pipeline/status.h"

namespace lastcot {

// lowdim = true leaves out colour and depth bytes (kept: camera names, sizes, parameters), for
// the light copy that keyframes and tokenize read.
pb::Episode EpisodeToProto(const Episode& ep, bool lowdim);
Result<Episode> EpisodeFromProto(const pb::Episode& p);
// Parses a serialised pb::Episode; `where` names the shard and record for errors.
Result<Episode> ParseEpisode(const std::string& bytes, const std::string& where);

}  // namespace lastcot
