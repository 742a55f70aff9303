// Tokenize stage: exact dataset statistics over all steps of all episodes, normalisation, and
// the state tokens that are the state latent targets z^s.
//
//   DIR/tokenize/dataset_statistics.json  OpenVLA's layout (+ Octo's p01/p99 and the masks)
//   DIR/tokenize/tokens-NNNNN.tfrecord    one pb::EpisodeTokens per ingested episode, in order
//   DIR/tokenize/manifest.json            options, statistics, round-trip error per dimension,
//                                         state_token_mapping (what the ids mean: bin index ->
//                                         id in the OpenVLA and the LaST0 vocabulary)
//
// Recipe section (every key optional):
//   tokenize:
//     state:  {mode: bounds_q99, mask: [true, ..., false], zero_constant_unmasked: false}
//     action: {mode: bounds_q99, mask: [...], zero_constant_unmasked: false}
//     tokenizer: {n_bins: 256, vocab: openvla, vocab_size: 32000, action_token_offset: 0}
// (the defaults shown; mode: bounds_q99 | normal; default mask: every dim not named "gripper";
// vocab: openvla (id = vocab_size - d), last0 (LaST0's <action_{256 - d}>: id =
// action_token_offset + 256 - d) or bins (id = d); normalize.h and tokenizer.h describe each key)
#pragma once

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunTokenize(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
