#include "formats/rlds/features_spec.h"

#include <string>

#include "pipeline/json_util.h"

namespace lastcot {
namespace {

using Json = nlohmann::json;

// features.json from a hostile or broken source must not overflow the stack.
constexpr int kMaxNesting = 64;

std::string ShortClassName(const Json& node) {
  const auto it = node.find("pythonClassName");
  if (it == node.end() || !it->is_string()) return "";
  const std::string full = it->get<std::string>();
  return full.substr(full.rfind('.') + 1);
}

// TFDS writes int64 proto fields as JSON strings ("64", "-1"); accept plain numbers too.
Result<int64_t> ParseDim(const Json& d) {
  if (d.is_number_integer()) return d.get<int64_t>();
  if (d.is_string()) {
    const std::string s = d.get<std::string>();
    size_t used = 0;
    try {
      const int64_t v = std::stoll(s, &used);
      if (used == s.size()) return v;
    } catch (const std::exception&) {
    }
  }
  return InvalidData("bad shape dimension " + DumpLine(d));
}

Result<std::vector<int64_t>> ParseShape(const Json& tensor) {
  std::vector<int64_t> shape;
  const auto it = tensor.find("shape");
  if (it == tensor.end() || !it->is_object()) return shape;  // {} = scalar
  const auto dims = it->find("dimensions");
  if (dims == it->end()) return shape;
  if (!dims->is_array()) return InvalidData("shape.dimensions is not a list");
  for (const Json& d : *dims) {
    LASTCOT_ASSIGN_OR_RETURN(int64_t v, ParseDim(d));
    if (v < -1) return InvalidData("bad shape dimension " + std::to_string(v));
    shape.push_back(v);
  }
  return shape;
}

std::string StringField(const Json& j, const char* key, const std::string& fallback) {
  const auto it = j.find(key);
  return it != j.end() && it->is_string() ? it->get<std::string>() : fallback;
}

Status Walk(const Json& node, const std::string& key, int sequence_depth, int nesting,
            std::vector<int64_t> outer_dims, FeatureSpecMap* out);

Status WalkLeaf(const Json& node, const std::string& key, int sequence_depth,
                const std::vector<int64_t>& outer_dims, FeatureSpecMap* out) {
  FeatureSpec spec;
  spec.type_name = ShortClassName(node);
  spec.in_steps = sequence_depth > 0;
  std::vector<int64_t> shape;
  if (const auto t = node.find("tensor"); t != node.end() && t->is_object()) {
    LASTCOT_ASSIGN_OR_RETURN(shape, ParseShape(*t));
    spec.kind =
        shape.empty() && spec.type_name != "Tensor" ? FeatureKind::kScalar : FeatureKind::kTensor;
    spec.dtype = StringField(*t, "dtype", "");
    spec.encoding = StringField(*t, "encoding", "none");
  } else if (const auto im = node.find("image"); im != node.end() && im->is_object()) {
    LASTCOT_ASSIGN_OR_RETURN(shape, ParseShape(*im));
    spec.kind = FeatureKind::kImage;
    spec.dtype = StringField(*im, "dtype", "uint8");
    // TFDS encodes images as PNG unless told otherwise.
    spec.encoding = StringField(*im, "encodingFormat", "png");
  } else if (node.contains("text")) {
    spec.kind = FeatureKind::kText;
    spec.dtype = "string";
  } else if (node.contains("classLabel")) {
    spec.kind = FeatureKind::kScalar;
    spec.dtype = "int64";
  } else {
    spec.kind = FeatureKind::kOther;
  }
  if (spec.kind != FeatureKind::kOther && spec.dtype.empty()) {
    return InvalidData("feature has no dtype");
  }
  spec.shape = outer_dims;
  spec.shape.insert(spec.shape.end(), shape.begin(), shape.end());
  (*out)[key] = std::move(spec);
  return Status::Ok();
}

Status Walk(const Json& node, const std::string& key, int sequence_depth, int nesting,
            std::vector<int64_t> outer_dims, FeatureSpecMap* out) {
  if (nesting > kMaxNesting) return InvalidData("features nested too deeply");
  if (!node.is_object()) return InvalidData("feature is not a JSON object");
  if (const auto fd = node.find("featuresDict"); fd != node.end()) {
    const auto features = fd->find("features");
    if (features == fd->end() || !features->is_object()) {
      return InvalidData("featuresDict has no 'features' object");
    }
    for (const auto& [name, child] : features->items()) {
      const std::string child_key = key.empty() ? name : key + "/" + name;
      LASTCOT_RETURN_IF_ERROR(Walk(child, child_key, sequence_depth, nesting + 1, outer_dims, out)
                                  .WithContext("'" + child_key + "'"));
    }
    return Status::Ok();
  }
  if (const auto seq = node.find("sequence"); seq != node.end()) {
    const auto inner = seq->find("feature");
    if (inner == seq->end()) return InvalidData("sequence has no 'feature'");
    // The outermost sequence is the step axis (T, implicit in in_steps); a sequence nested in
    // it gives each step a further leading dimension of its declared length.
    if (sequence_depth > 0) {
      int64_t length = -1;
      if (const auto len = seq->find("length"); len != seq->end()) {
        LASTCOT_ASSIGN_OR_RETURN(length, ParseDim(*len));
      }
      outer_dims.push_back(length < 0 ? -1 : length);
    }
    return Walk(*inner, key, sequence_depth + 1, nesting + 1, std::move(outer_dims), out);
  }
  if (key.empty()) return InvalidData("top level is not a FeaturesDict");
  return WalkLeaf(node, key, sequence_depth, outer_dims, out);
}

}  // namespace

const char* FeatureKindName(FeatureKind kind) {
  switch (kind) {
    case FeatureKind::kTensor:
      return "tensor";
    case FeatureKind::kScalar:
      return "scalar";
    case FeatureKind::kImage:
      return "image";
    case FeatureKind::kText:
      return "text";
    case FeatureKind::kOther:
      return "other";
  }
  return "other";
}

const char* WireListName(WireList list) {
  switch (list) {
    case WireList::kBytes:
      return "bytes_list";
    case WireList::kFloat:
      return "float_list";
    case WireList::kInt64:
      return "int64_list";
  }
  return "?";
}

int64_t FeatureSpec::ElementSize() const {
  int64_t n = 1;
  for (int64_t d : shape) {
    if (d < 0) return -1;
    n *= d;
  }
  return n;
}

int64_t FeatureSpec::ListEntriesPerElement() const {
  const bool blob = kind == FeatureKind::kImage || kind == FeatureKind::kOther ||
                    kind == FeatureKind::kText || (encoding != "none" && !encoding.empty());
  return blob ? 1 : ElementSize();
}

WireList FeatureSpec::wire_list() const {
  if (kind == FeatureKind::kImage || kind == FeatureKind::kText || kind == FeatureKind::kOther) {
    return WireList::kBytes;
  }
  if (encoding != "none" && !encoding.empty()) return WireList::kBytes;  // serialised tensor
  if (dtype.rfind("float", 0) == 0 || dtype == "bfloat16") return WireList::kFloat;
  if (dtype == "string") return WireList::kBytes;
  return WireList::kInt64;  // int*, uint*, bool
}

bool FeatureSpec::is_numeric() const {
  return (kind == FeatureKind::kTensor || kind == FeatureKind::kScalar) &&
         wire_list() != WireList::kBytes;
}

Result<FeatureSpecMap> ParseFeaturesJson(const nlohmann::json& root) {
  FeatureSpecMap out;
  LASTCOT_RETURN_IF_ERROR(Walk(root, "", 0, 0, {}, &out));
  return out;
}

Result<FeatureSpecMap> LoadFeaturesJson(const std::string& path) {
  LASTCOT_ASSIGN_OR_RETURN(Json j, LoadJsonFile(path));
  Result<FeatureSpecMap> spec = ParseFeaturesJson(j);
  if (!spec.ok()) return spec.status().WithContext(path);
  return spec;
}

}  // namespace lastcot
