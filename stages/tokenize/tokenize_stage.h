// Tokenize stage: exact dataset statistics over all steps of all episodes, normalisation, and
// the state tokens that are the state latent targets z^s.
//
//   DIR/tokenize/dataset_statistics.json  OpenVLA's layout (+ Octo's p01/p99 and the masks)
//   DIR/tokenize/tokens-NNNNN.tfrecord    one pb::EpisodeTokens per ingested episode, in order
//   DIR/tokenize/manifest.json            options, statistics, round-trip error per dimension
//
// Recipe section (every key optional):
//   tokenize:
//     state:  {mode: bounds_q99, mask: [true, ..., false], zero_constant_unmasked: false}
//     action: {mode: bounds_q99, mask: [...], zero_constant_unmasked: false}
//     tokenizer: {n_bins: 256, vocab_size: 32000}
// (the defaults shown; mode: bounds_q99 | normal; default mask: every dim not named "gripper";
// normalize.h and tokenizer.h describe each key)
#pragma once

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunTokenize(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
