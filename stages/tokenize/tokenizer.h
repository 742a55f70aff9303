// OpenVLA's uniform-bin action tokenizer (prismatic/vla/action_tokenizer.py; LaST0 uses the same
// for its state latents, janus/models/action_tokenizer.py), reproduced bit for bit:
//   bins        = np.linspace(-1, 1, n_bins)                      (n_bins = 256)
//   bin_centers = (bins[:-1] + bins[1:]) / 2                       (n_bins - 1 centres)
//   encode:  d = np.digitize(np.clip(x, -1, 1), bins)  in 1..n_bins (bins[d-1] <= x < bins[d];
//            x == 1 gives n_bins); token = vocab_size - d
//   decode:  idx = clip(vocab_size - token - 1, 0, n_bins - 2); x = bin_centers[idx]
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
#include <vector>

#include "pipeline/status.h"

namespace lastcot::tokenize {

struct TokenizerOptions {
  int32_t n_bins = 256;
  int32_t vocab_size = 32000;  // OpenVLA: Llama-2's tokenizer.vocab_size

  // Keys "n_bins", "vocab_size" (integers); unknown keys are kInvalidArgument naming them.
  static Result<TokenizerOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
  // n_bins in [2, 1<<20]; vocab_size >= n_bins (token ids stay >= 0).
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
  int32_t EncodeToken(double x) const { return options_.vocab_size - EncodeBin(x); }
  // Any token id; ids outside the action range are clipped to the first/last centre like OpenVLA.
  double DecodeToken(int32_t token_id) const;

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
