// Per-dimension normalisation of actions / states from dataset statistics, as OpenVLA does it
// (field notes "Statistics and normalisation"):
//   BOUNDS_Q99: y = clip(2 (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1)
//   NORMAL:     y = (x - mean) / (std + 1e-8)
// Dims with mask false pass through unchanged. Masked dims with min == max (unused dims) map to 0.
// OpenVLA's RLDS loader zeroes min == max dims even where the mask is false (in its BOUNDS modes);
// `zero_constant_unmasked` does that in either mode (recalled from OpenVLA's data_utils.py, not
// re-checked here, so it is off by default).
// Arithmetic is float64 in the exact operation order above (OpenVLA runs it in float32 inside TF,
// so a value sitting within float32 rounding of a bin edge may land in the neighbouring bin).
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(NormalizeOptions opt,
//   NormalizeOptions::FromJson(recipe["normalize"])); LASTCOT_ASSIGN_OR_RETURN(Normalizer norm,
//   Normalizer::Create(opt, state_stats)); norm.Normalize(row, out_row);
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/status.h"
#include "pipeline/statistics.h"

namespace lastcot::tokenize {

enum class Mode { kBoundsQ99, kNormal };

const char* ModeName(Mode mode);  // "bounds_q99", "normal"
Result<Mode> ParseMode(const std::string& name);

// Default mask: true for every dim except those whose name contains "gripper" (case-insensitive).
std::vector<bool> DefaultMask(const std::vector<std::string>& names);

struct NormalizeOptions {
  Mode mode = Mode::kBoundsQ99;
  // One entry per dim, true = normalise. Empty = DefaultMask(names) at Normalizer::Create.
  std::vector<bool> mask;
  // Also map min == max dims to 0 where the mask is false (OpenVLA's loader; see header comment).
  bool zero_constant_unmasked = false;

  // Keys: "mode" ("bounds_q99" | "normal"), "mask" (array of bools), "zero_constant_unmasked".
  // Missing keys keep their defaults; unknown keys are kInvalidArgument naming all of them.
  static Result<NormalizeOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;  // mask written only when set
  Status Validate() const;        // FromJson already validates; for options built in code
  // The mask actually used for these names (the explicit one or DefaultMask).
  std::vector<bool> ResolveMask(const std::vector<std::string>& names) const;
};

class Normalizer {
 public:
  // `stats` as from StatsAccumulator::Finish (names used for the default mask). Errors: an explicit
  // mask whose size differs from stats.size(), non-finite statistics, q99 < q01, std < 0.
  static Result<Normalizer> Create(const NormalizeOptions& options, std::vector<DimStats> stats);

  int dims() const { return static_cast<int>(stats_.size()); }
  Mode mode() const { return mode_; }
  const std::vector<bool>& mask() const { return mask_; }
  const std::vector<DimStats>& stats() const { return stats_; }

  double NormalizeValue(int dim, double x) const;
  // Inverse of the unclipped map: BOUNDS_Q99 x = 0.5 (y + 1) (q99 - q01 + 1e-8) + q01, NORMAL
  // x = y (std + 1e-8) + mean; zeroed dims give back their constant (min); unmasked dims pass.
  double UnnormalizeValue(int dim, double y) const;
  // Whole rows of dims() values; `out` may equal `in`.
  void Normalize(const double* in, double* out) const;
  void Unnormalize(const double* in, double* out) const;

 private:
  Mode mode_ = Mode::kBoundsQ99;
  std::vector<DimStats> stats_;
  std::vector<bool> mask_;
  std::vector<bool> zero_;  // dim maps to 0
};

}  // namespace lastcot::tokenize
