#include "stages/tokenize/normalize.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <utility>

namespace lastcot::tokenize {

namespace {
constexpr double kEps = 1e-8;  // OpenVLA's epsilon in both modes

std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}
}  // namespace

const char* ModeName(Mode mode) {
  switch (mode) {
    case Mode::kBoundsQ99:
      return "bounds_q99";
    case Mode::kNormal:
      return "normal";
  }
  return "?";
}

Result<Mode> ParseMode(const std::string& name) {
  if (name == "bounds_q99") return Mode::kBoundsQ99;
  if (name == "normal") return Mode::kNormal;
  return InvalidArgument("normalize: unknown mode \"" + name +
                         "\" (expected \"bounds_q99\" or \"normal\")");
}

std::vector<bool> DefaultMask(const std::vector<std::string>& names) {
  std::vector<bool> m;
  m.reserve(names.size());
  for (const std::string& n : names) m.push_back(Lower(n).find("gripper") == std::string::npos);
  return m;
}

Result<NormalizeOptions> NormalizeOptions::FromJson(const nlohmann::json& j) {
  NormalizeOptions o;
  if (j.is_null()) return o;
  if (!j.is_object()) return InvalidArgument("normalize options: expected an object");
  std::string unknown;
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& k = it.key();
    if (k == "mode") {
      if (!it->is_string()) return InvalidArgument("normalize options: \"mode\" must be a string");
      LASTCOT_ASSIGN_OR_RETURN(o.mode, ParseMode(it->get<std::string>()));
    } else if (k == "mask") {
      if (!it->is_array()) return InvalidArgument("normalize options: \"mask\" must be an array");
      for (size_t i = 0; i < it->size(); ++i) {
        if (!(*it)[i].is_boolean()) {
          return InvalidArgument("normalize options: mask[" + std::to_string(i) +
                                 "] must be true or false");
        }
        o.mask.push_back((*it)[i].get<bool>());
      }
    } else if (k == "zero_constant_unmasked") {
      if (!it->is_boolean()) {
        return InvalidArgument("normalize options: \"zero_constant_unmasked\" must be a bool");
      }
      o.zero_constant_unmasked = it->get<bool>();
    } else {
      unknown += (unknown.empty() ? "" : ", ") + k;
    }
  }
  if (!unknown.empty()) {
    return InvalidArgument("normalize options: unknown key(s): " + unknown +
                           " (known: mode, mask, zero_constant_unmasked)");
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

nlohmann::json NormalizeOptions::ToJson() const {
  nlohmann::json j;
  j["mode"] = ModeName(mode);
  if (!mask.empty()) {
    nlohmann::json m = nlohmann::json::array();
    for (bool b : mask) m.push_back(b);
    j["mask"] = m;
  }
  j["zero_constant_unmasked"] = zero_constant_unmasked;
  return j;
}

Status NormalizeOptions::Validate() const {
  if (mode != Mode::kBoundsQ99 && mode != Mode::kNormal) {
    return InvalidArgument("normalize options: invalid mode");
  }
  return Status::Ok();
}

std::vector<bool> NormalizeOptions::ResolveMask(const std::vector<std::string>& names) const {
  return mask.empty() ? DefaultMask(names) : mask;
}

Result<Normalizer> Normalizer::Create(const NormalizeOptions& options,
                                      std::vector<DimStats> stats) {
  LASTCOT_RETURN_IF_ERROR(options.Validate());
  std::vector<std::string> names;
  for (const DimStats& s : stats) names.push_back(s.name);
  if (!options.mask.empty() && options.mask.size() != stats.size()) {
    return InvalidArgument("normalize: mask has " + std::to_string(options.mask.size()) +
                           " entries for " + std::to_string(stats.size()) + " dims");
  }
  for (const DimStats& s : stats) {
    const std::string where = "normalize: dim " + s.name + ": ";
    for (double v : {s.mean, s.std, s.min, s.max, s.q01, s.q99}) {
      if (!std::isfinite(v)) return InvalidData(where + "non-finite statistics");
    }
    if (s.q99 < s.q01) return InvalidData(where + "q99 < q01");
    if (s.max < s.min) return InvalidData(where + "max < min");
    if (s.std < 0) return InvalidData(where + "negative std");
  }
  Normalizer n;
  n.mode_ = options.mode;
  n.mask_ = options.ResolveMask(names);
  n.stats_ = std::move(stats);
  for (size_t d = 0; d < n.stats_.size(); ++d) {
    const bool constant = n.stats_[d].min == n.stats_[d].max;
    n.zero_.push_back(constant && (n.mask_[d] || options.zero_constant_unmasked));
  }
  return n;
}

double Normalizer::NormalizeValue(int dim, double x) const {
  if (zero_[dim]) return 0.0;
  if (!mask_[dim]) return x;
  const DimStats& s = stats_[dim];
  if (mode_ == Mode::kNormal) return (x - s.mean) / (s.std + kEps);
  const double y = 2.0 * (x - s.q01) / (s.q99 - s.q01 + kEps) - 1.0;
  return std::clamp(y, -1.0, 1.0);
}

double Normalizer::UnnormalizeValue(int dim, double y) const {
  const DimStats& s = stats_[dim];
  if (zero_[dim]) return s.min;
  if (!mask_[dim]) return y;
  if (mode_ == Mode::kNormal) return y * (s.std + kEps) + s.mean;
  return 0.5 * (y + 1.0) * (s.q99 - s.q01 + kEps) + s.q01;
}

void Normalizer::Normalize(const double* in, double* out) const {
  for (int d = 0; d < dims(); ++d) out[d] = NormalizeValue(d, in[d]);
}

void Normalizer::Unnormalize(const double* in, double* out) const {
  for (int d = 0; d < dims(); ++d) out[d] = UnnormalizeValue(d, in[d]);
}

}  // namespace lastcot::tokenize
