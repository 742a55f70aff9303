#include "stages/tokenize/tokenizer.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace lastcot::tokenize {

namespace {
constexpr int32_t kMaxBins = 1 << 20;
}

const char* VocabName(Vocab vocab) {
  switch (vocab) {
    case Vocab::kOpenVla:
      return "openvla";
    case Vocab::kLast0:
      return "last0";
    case Vocab::kBins:
      return "bins";
  }
  return "?";
}

Result<Vocab> ParseVocab(const std::string& name) {
  if (name == "openvla") return Vocab::kOpenVla;
  if (name == "last0") return Vocab::kLast0;
  if (name == "bins") return Vocab::kBins;
  return InvalidArgument("tokenizer options: unknown vocab \"" + name +
                         "\" (expected \"openvla\", \"last0\" or \"bins\")");
}

Result<TokenizerOptions> TokenizerOptions::FromJson(const nlohmann::json& j) {
  TokenizerOptions o;
  if (j.is_null()) return o;
  if (!j.is_object()) return InvalidArgument("tokenizer options: expected an object");
  std::string unknown;
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& k = it.key();
    if (k == "vocab") {
      if (!it->is_string()) {
        return InvalidArgument("tokenizer options: \"vocab\" must be a string, got " + it->dump());
      }
      LASTCOT_ASSIGN_OR_RETURN(o.vocab, ParseVocab(it->get<std::string>()));
      continue;
    }
    int32_t* field = k == "n_bins"                ? &o.n_bins
                     : k == "vocab_size"          ? &o.vocab_size
                     : k == "action_token_offset" ? &o.action_token_offset
                                                  : nullptr;
    if (field == nullptr) {
      unknown += (unknown.empty() ? "" : ", ") + k;
      continue;
    }
    if (!it->is_number_integer() || it->get<int64_t>() < INT32_MIN ||
        it->get<int64_t>() > INT32_MAX) {
      return InvalidArgument("tokenizer options: \"" + k + "\" must be an integer, got " +
                             it->dump());
    }
    *field = static_cast<int32_t>(it->get<int64_t>());
  }
  if (!unknown.empty()) {
    return InvalidArgument("tokenizer options: unknown key(s): " + unknown +
                           " (known: n_bins, vocab, vocab_size, action_token_offset)");
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

nlohmann::json TokenizerOptions::ToJson() const {
  return nlohmann::json{{"n_bins", n_bins},
                        {"vocab", VocabName(vocab)},
                        {"vocab_size", vocab_size},
                        {"action_token_offset", action_token_offset}};
}

Status TokenizerOptions::Validate() const {
  if (n_bins < 2 || n_bins > kMaxBins) {
    return InvalidArgument("tokenizer options: n_bins must be in [2, " + std::to_string(kMaxBins) +
                           "], got " + std::to_string(n_bins));
  }
  if (vocab_size < n_bins) {
    return InvalidArgument("tokenizer options: vocab_size (" + std::to_string(vocab_size) +
                           ") must be >= n_bins (" + std::to_string(n_bins) + ")");
  }
  if (vocab == Vocab::kLast0 && n_bins > kLast0ActionTokens) {
    return InvalidArgument("tokenizer options: n_bins (" + std::to_string(n_bins) +
                           ") must be <= 256 with vocab last0 (LaST0 has 256 <action_i> tokens)");
  }
  if (action_token_offset < 0 || action_token_offset > INT32_MAX - (kLast0ActionTokens - 1)) {
    return InvalidArgument("tokenizer options: action_token_offset must be in [0, " +
                           std::to_string(INT32_MAX - (kLast0ActionTokens - 1)) + "], got " +
                           std::to_string(action_token_offset));
  }
  return Status::Ok();
}

std::vector<double> NumpyLinspace(double start, double stop, int64_t num) {
  std::vector<double> y;
  if (num <= 0) return y;
  y.resize(num);
  if (num == 1) {
    y[0] = start;  // numpy: y = arange(1) * delta + start
    return y;
  }
  const double div = static_cast<double>(num - 1);
  const double delta = stop - start;
  const double step = delta / div;
  for (int64_t i = 0; i < num; ++i) {
    const double fi = static_cast<double>(i);
    // numpy's denormal branch (step == 0): y = arange / div * delta.
    y[i] = (step == 0.0 ? fi / div * delta : fi * step) + start;
  }
  y[num - 1] = stop;
  return y;
}

Result<ActionTokenizer> ActionTokenizer::Create(const TokenizerOptions& options) {
  LASTCOT_RETURN_IF_ERROR(options.Validate());
  ActionTokenizer t;
  t.options_ = options;
  t.bins_ = NumpyLinspace(-1.0, 1.0, options.n_bins);
  t.centers_.resize(options.n_bins - 1);
  for (int32_t i = 0; i + 1 < options.n_bins; ++i) {
    t.centers_[i] = (t.bins_[i] + t.bins_[i + 1]) / 2.0;
  }
  return t;
}

int32_t ActionTokenizer::EncodeBin(double x) const {
  const double c = std::clamp(x, -1.0, 1.0);  // NaN stays NaN, like np.clip
  // np.digitize(c, bins) for increasing bins, right=False == np.searchsorted(bins, c, 'right').
  return static_cast<int32_t>(std::upper_bound(bins_.begin(), bins_.end(), c) - bins_.begin());
}

double ActionTokenizer::DecodeToken(int32_t token_id) const {
  const int64_t idx =
      std::clamp<int64_t>(BinOfId(options_.vocab, token_id) - 1, 0, options_.n_bins - 2);
  return centers_[idx];
}

int32_t ActionTokenizer::IdOfBin(Vocab vocab, int32_t d) const {
  switch (vocab) {
    case Vocab::kOpenVla:
      return options_.vocab_size - d;
    case Vocab::kLast0:
      return options_.action_token_offset + (kLast0ActionTokens - d);
    case Vocab::kBins:
      return d;
  }
  return d;
}

int64_t ActionTokenizer::BinOfId(Vocab vocab, int32_t id) const {
  switch (vocab) {
    case Vocab::kOpenVla:
      return int64_t{options_.vocab_size} - id;
    case Vocab::kLast0:
      return int64_t{options_.action_token_offset} + kLast0ActionTokens - id;
    case Vocab::kBins:
      return id;
  }
  return id;
}

nlohmann::json ActionTokenizer::MappingJson() const {
  const TokenizerOptions& o = options_;
  nlohmann::json m;
  m["vocab"] = VocabName(o.vocab);
  m["bin"] =
      "d = np.digitize(np.clip(x, -1, 1), np.linspace(-1, 1, n_bins)), 1..n_bins, of the "
      "normalised value x";
  m["n_bins"] = o.n_bins;
  m["decode"] =
      "x = bin_centers[clip(d - 1, 0, n_bins - 2)], bin_centers = (bins[:-1] + bins[1:]) / 2";
  m["openvla"] = {{"id", "vocab_size - d"},
                  {"vocab_size", o.vocab_size},
                  {"source", "openvla/openvla prismatic/vla/action_tokenizer.py"}};
  if (o.n_bins <= kLast0ActionTokens) {
    m["last0"] = {
        {"id", "action_token_offset + 256 - d"},
        {"token", "<action_{256 - d}>"},
        {"action_token_offset", o.action_token_offset},
        {"last0_formula",
         "len(tokenizer) - 3 - d (ActionTokenizer(tokenizer, need_to_sub=3)); equal to id when "
         "action_token_offset = len(tokenizer) - 259 = the id of <action_0>"},
        {"source",
         "buaaplay/last0 janus/models/action_tokenizer.py, processing_vlm.py, "
         "scripts/train.py"}};
  }
  m["bins"] = {{"id", "d"}};
  m["written"] = m[VocabName(o.vocab)]["id"];
  // The table is a convenience beside the formulas; past a few thousand bins it would dominate
  // the manifest.
  if (o.n_bins > 4096) return m;
  nlohmann::json ids;
  std::vector<int32_t> bin(o.n_bins), openvla(o.n_bins), last0;
  for (int32_t d = 1; d <= o.n_bins; ++d) {
    bin[d - 1] = d;
    openvla[d - 1] = IdOfBin(Vocab::kOpenVla, d);
    if (o.n_bins <= kLast0ActionTokens) last0.push_back(IdOfBin(Vocab::kLast0, d));
  }
  ids["bin"] = bin;
  ids["openvla"] = openvla;
  if (!last0.empty()) ids["last0"] = last0;
  m["ids"] = ids;  // ids[v][d - 1]: the id of bin d in vocabulary v
  return m;
}

Result<std::vector<int32_t>> ActionTokenizer::EncodeBins(const std::vector<double>& x) const {
  std::vector<int32_t> out;
  out.reserve(x.size());
  for (size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i])) {
      return InvalidData("tokenizer: value " + std::to_string(i) + " is not finite");
    }
    out.push_back(EncodeBin(x[i]));
  }
  return out;
}

Result<std::vector<int32_t>> ActionTokenizer::Encode(const std::vector<double>& x) const {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<int32_t> d, EncodeBins(x));
  for (int32_t& v : d) v = IdOfBin(options_.vocab, v);
  return d;
}

std::vector<double> ActionTokenizer::Decode(const std::vector<int32_t>& token_ids) const {
  std::vector<double> out;
  out.reserve(token_ids.size());
  for (int32_t id : token_ids) out.push_back(DecodeToken(id));
  return out;
}

RoundTripAccumulator::RoundTripAccumulator(const ActionTokenizer& tokenizer, int dims)
    : tokenizer_(&tokenizer), dims_(dims), max_(dims, 0.0), sum_(dims, 0.0L) {}

void RoundTripAccumulator::Add(const double* row) {
  for (int d = 0; d < dims_; ++d) {
    const double err = std::fabs(row[d] - tokenizer_->DecodeToken(tokenizer_->EncodeToken(row[d])));
    max_[d] = std::max(max_[d], err);
    sum_[d] += err;
  }
  ++rows_;
}

std::vector<RoundTripError> RoundTripAccumulator::Finish() const {
  std::vector<RoundTripError> out(dims_);
  for (int d = 0; d < dims_; ++d) {
    out[d].max_abs = max_[d];
    out[d].mean_abs = rows_ > 0 ? static_cast<double>(sum_[d] / rows_) : 0.0;
    out[d].count = rows_;
  }
  return out;
}

std::vector<RoundTripError> ComputeRoundTripError(const ActionTokenizer& tokenizer,
                                                  const double* values, int64_t rows, int dims) {
  RoundTripAccumulator acc(tokenizer, dims);
  for (int64_t r = 0; r < rows; ++r) acc.Add(values + r * dims);
  return acc.Finish();
}

}  // namespace lastcot::tokenize
