// OpenVLA's uniform-bin action tokenizer (prismatic/vla/action_tokenizer.py; LaST0 uses the same
// binning for its state latents, janus/models/action_tokenizer.py), reproduced bit for bit:
//   bins        = np.linspace(-1, 1, n_bins)                      (n_bins = 256)
//   bin_centers = (bins[:-1] + bins[1:]) / 2                       (n_bins - 1 centres)
//   encode:  d = np.digitize(np.clip(x, -1, 1), bins)  in 1..n_bins (bins[d-1] <= x < bins[d];
//            x == 1 gives n_bins); token = the id of bin d in the chosen vocabulary (below)
//   decode:  d = the bin of the id; x = bin_centers[clip(d - 1, 0, n_bins - 2)]
// The vocabularies (`vocab`) differ only in how bin d becomes an id:
//   openvla  id = vocab_size - d           OpenVLA: the last n_bins ids of Llama-2's 32000
//   last0    id = action_token_offset + 256 - d
//            LaST0 (buaaplay/last0; action_tokenizer.py and processing_vlm.py read at 6eeee58,
//            scripts/train.py at 410f43f): VLChatProcessor.__init__ adds the 256 special tokens
//            <action_0>..<action_255> to Janus' tokenizer (ids base..base + 255, in order);
//            train.py's 3 latent tokens <|latent_start|>, <|latent_pad|>, <|latent_end|> follow
//            them (added by processing_vlm.py at HEAD 7ab0ffa, field notes; the 6eeee58 copy
//            lacks them, so there they come with the checkpoint's tokenizer files). train.py
//            builds ActionTokenizer(tokenizer, need_to_sub=3): my_vocab_size = len(tokenizer) -
//            3, and __call__ is tokenizer.decode(my_vocab_size - np.digitize(np.clip(x, -1, 1),
//            np.linspace(-1, 1, 256))), which collate_fn encodes back to ids: bin d is the id
//            len(tokenizer) - 3 - d, the token <action_{256 - d}>. len(tokenizer) depends on the
//            checkpoint, so it is an option: action_token_offset = the id of <action_0> =
//            len(tokenizer) - 3 - 256 gives LaST0's ids; 0 (the default) gives the k of
//            <action_k>, which does not depend on the checkpoint's tokenizer.
//   bins     id = d                        the tokenizer-independent bin index
// Inputs are values already normalised to [-1, 1] (see normalize.h). NaN follows numpy
// (np.clip keeps NaN, np.digitize puts it past the last edge: d = n_bins); the vector helpers
// reject non-finite inputs instead.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(TokenizerOptions o, TokenizerOptions::FromJson(recipe["tokenizer"]));
//   LASTCOT_ASSIGN_OR_RETURN(ActionTokenizer tok, ActionTokenizer::Create(o));
//   int32_t id = tok.EncodeToken(normalised_value);   double back = tok.DecodeToken(id);
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/status.h"

namespace lastcot::tokenize {

// How a bin index becomes a token id (header comment).
enum class Vocab { kOpenVla, kLast0, kBins };

const char* VocabName(Vocab vocab);  // "openvla", "last0", "bins"
Result<Vocab> ParseVocab(const std::string& name);

// LaST0's constants (header comment): the <action_i> tokens processing_vlm.py adds and the latent
// tokens after them that ActionTokenizer's need_to_sub skips.
inline constexpr int32_t kLast0ActionTokens = 256;
inline constexpr int32_t kLast0LatentTokens = 3;

struct TokenizerOptions {
  // Bins over [-1, 1]; 2..1<<20, default 256 (OpenVLA and LaST0). At most 256 with vocab last0,
  // which has 256 action tokens. Change only for a model trained with another bin count.
  int32_t n_bins = 256;
  // OpenVLA's vocabulary size (Llama-2's tokenizer.vocab_size, 32000 by default): the ids of
  // vocab openvla, and the OpenVLA column of the manifest's mapping in the other vocabularies.
  // >= n_bins. Change for an OpenVLA-style model on another base tokenizer.
  int32_t vocab_size = 32000;
  // Which ids are written: openvla (default; OpenVLA and the Bridge recipe), last0 (what LaST0
  // embeds; the LaST0 recipes), bins (the bin index d).
  Vocab vocab = Vocab::kOpenVla;
  // vocab last0 only: the id of <action_0> in LaST0's tokenizer, len(tokenizer) - 259 for its
  // VLChatProcessor (print tokenizer.convert_tokens_to_ids("<action_0>") of the checkpoint).
  // 0 (default) writes k of <action_k>, 0..255, independent of the checkpoint; set it to write
  // LaST0's token ids themselves. 0..INT32_MAX - 255.
  int32_t action_token_offset = 0;

  // Keys "n_bins", "vocab_size", "action_token_offset" (integers), "vocab" (string); unknown
  // keys are kInvalidArgument naming them.
  static Result<TokenizerOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
  // Ranges above; messages name the field.
  Status Validate() const;
};

// np.linspace(start, stop, num) exactly: step = (stop - start) / (num - 1), y[i] = i * step +
// start, y[num - 1] = stop (num >= 2; num == 1 gives {start}; num <= 0 gives {}).
std::vector<double> NumpyLinspace(double start, double stop, int64_t num);

class ActionTokenizer {
 public:
  static Result<ActionTokenizer> Create(const TokenizerOptions& options);

  const TokenizerOptions& options() const { return options_; }
  const std::vector<double>& bins() const { return bins_; }            // n_bins edges
  const std::vector<double>& bin_centers() const { return centers_; }  // n_bins - 1 centres

  // np.digitize(np.clip(x, -1, 1), bins): 1..n_bins.
  int32_t EncodeBin(double x) const;
  int32_t EncodeToken(double x) const { return IdOfBin(options_.vocab, EncodeBin(x)); }
  // Any token id; ids outside the action range are clipped to the first/last centre like OpenVLA
  // (and LaST0's decode_token_ids_to_actions).
  double DecodeToken(int32_t token_id) const;

  // Bin d (1..n_bins) as an id of `vocab` with these options' parameters, and back (the inverse
  // for any id; out-of-range bins for ids outside the vocabulary's action range).
  int32_t IdOfBin(Vocab vocab, int32_t d) const;
  int64_t BinOfId(Vocab vocab, int32_t id) const;

  // What the written ids mean and how to convert them: the vocabulary, the formulas of every
  // vocabulary with their parameters, and the written id of every bin. Stored in the tokenize
  // manifest ("state_token_mapping") and the assemble schema (latents.state.mapping).
  nlohmann::json MappingJson() const;

  // Vectors; kInvalidData naming the index of the first non-finite value.
  Result<std::vector<int32_t>> EncodeBins(const std::vector<double>& x) const;
  Result<std::vector<int32_t>> Encode(const std::vector<double>& x) const;
  std::vector<double> Decode(const std::vector<int32_t>& token_ids) const;

 private:
  TokenizerOptions options_;
  std::vector<double> bins_;
  std::vector<double> centers_;
};

// Per-dim quantisation error |x - decode(encode(x))| over normalised values.
struct RoundTripError {
  double max_abs = 0.0;
  double mean_abs = 0.0;
  int64_t count = 0;
};

// Streaming: Add() one row of `dims` normalised values per step, then Finish(). Keeps a pointer to
// `tokenizer`, which must outlive it.
class RoundTripAccumulator {
 public:
  RoundTripAccumulator(const ActionTokenizer& tokenizer, int dims);
  void Add(const double* row);
  std::vector<RoundTripError> Finish() const;

 private:
  const ActionTokenizer* tokenizer_;
  int dims_;
  std::vector<double> max_;
  std::vector<long double> sum_;
  int64_t rows_ = 0;
};

// Convenience over a row-major rows x dims block.
std::vector<RoundTripError> ComputeRoundTripError(const ActionTokenizer& tokenizer,
                                                  const double* values, int64_t rows, int dims);

}  // namespace lastcot::tokenize
