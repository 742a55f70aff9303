#include "pipeline/json_util.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cstring>
#include <set>

#include "pipeline/files.h"

namespace lastcot {
namespace {

Json ScalarToJson(const YAML::Node& n) {
  const std::string& s = n.Scalar();
  if (n.Tag() == "!") return s;  // quoted in the source: keep it a string
  if (s == "null" || s == "~" || s.empty()) return nullptr;
  if (s == "true" || s == "True" || s == "TRUE") return true;
  if (s == "false" || s == "False" || s == "FALSE") return false;
  try {
    size_t pos = 0;
    long long v = std::stoll(s, &pos);
    if (pos == s.size()) return v;
  } catch (...) {
  }
  try {
    size_t pos = 0;
    double v = std::stod(s, &pos);
    if (pos == s.size()) return v;
  } catch (...) {
  }
  return s;
}

Json NodeToJson(const YAML::Node& n) {
  switch (n.Type()) {
    case YAML::NodeType::Null:
    case YAML::NodeType::Undefined:
      return nullptr;
    case YAML::NodeType::Scalar:
      return ScalarToJson(n);
    case YAML::NodeType::Sequence: {
      Json a = Json::array();
      for (const auto& e : n) a.push_back(NodeToJson(e));
      return a;
    }
    case YAML::NodeType::Map: {
      Json o = Json::object();
      for (const auto& kv : n) o[kv.first.as<std::string>()] = NodeToJson(kv.second);
      return o;
    }
  }
  return nullptr;
}

}  // namespace

size_t InvalidUtf8At(std::string_view s) {
  size_t i = 0;
  while (i < s.size()) {
    const uint8_t c = static_cast<uint8_t>(s[i]);
    size_t n = 0;
    uint32_t cp = 0;
    if (c < 0x80) {
      ++i;
      continue;
    } else if ((c & 0xE0) == 0xC0) {
      n = 1;
      cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      n = 2;
      cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      n = 3;
      cp = c & 0x07;
    } else {
      return i;
    }
    if (s.size() - i <= n) return i;
    for (size_t k = 1; k <= n; ++k) {
      const uint8_t cc = static_cast<uint8_t>(s[i + k]);
      if ((cc & 0xC0) != 0x80) return i;
      cp = (cp << 6) | (cc & 0x3F);
    }
    static const uint32_t kMin[4] = {0, 0x80, 0x800, 0x10000};
    if (cp < kMin[n] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return i;
    i += n + 1;
  }
  return std::string::npos;
}

namespace {
// The first string (key or value) that is not UTF-8, as "path: byte N".
std::string FirstNonUtf8(const Json& j, const std::string& path) {
  if (j.is_string()) {
    const size_t at = InvalidUtf8At(j.get_ref<const std::string&>());
    return at == std::string::npos ? "" : (path.empty() ? "a value" : path) + ": byte " + std::to_string(at);
  }
  if (j.is_object()) {
    for (const auto& [k, v] : j.items()) {
      const std::string p = path.empty() ? k : path + "." + k;
      if (InvalidUtf8At(k) != std::string::npos) return "a key under '" + path + "'";
      std::string bad = FirstNonUtf8(v, p);
      if (!bad.empty()) return bad;
    }
  }
  if (j.is_array()) {
    for (size_t i = 0; i < j.size(); ++i) {
      std::string bad = FirstNonUtf8(j[i], path + "[" + std::to_string(i) + "]");
      if (!bad.empty()) return bad;
    }
  }
  return "";
}
}  // namespace

Result<Json> ParseYaml(const std::string& text, const std::string& what) {
  Json j;
  try {
    j = NodeToJson(YAML::Load(text));
  } catch (const YAML::Exception& e) {
    return InvalidArgument(what + ": YAML error: " + e.what());
  }
  // yaml-cpp passes bytes through unchecked; JSON (and every manifest) needs UTF-8.
  const std::string bad = FirstNonUtf8(j, "");
  if (!bad.empty()) return InvalidArgument(what + ": text that is not valid UTF-8 at " + bad);
  return j;
}

Result<Json> LoadYamlFile(const std::string& path) {
  LASTCOT_ASSIGN_OR_RETURN(std::string text, ReadFileToString(path));
  return ParseYaml(text, path);
}

Result<Json> LoadJsonFile(const std::string& path) {
  LASTCOT_ASSIGN_OR_RETURN(std::string text, ReadFileToString(path));
  try {
    return Json::parse(text);
  } catch (const std::exception& e) {
    return InvalidData(path + ": JSON error: " + e.what());
  }
}

std::string DumpLine(const Json& j) {
  return j.dump(-1, ' ', false, Json::error_handler_t::replace);
}

std::string DumpJson(const Json& j) {
  return j.dump(2, ' ', false, Json::error_handler_t::replace) + "\n";
}

Status ApplyOverride(Json* j, const std::string& assignment) {
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0) {
    return InvalidArgument("--set '" + assignment + "': expected key.path=value");
  }
  const std::string path = assignment.substr(0, eq);
  LASTCOT_ASSIGN_OR_RETURN(Json value, ParseYaml(assignment.substr(eq + 1), "--set " + path));
  Json* cur = j;
  size_t start = 0;
  while (true) {
    const size_t dot = path.find('.', start);
    const std::string key = path.substr(start, dot == std::string::npos ? dot : dot - start);
    if (key.empty()) return InvalidArgument("--set '" + assignment + "': empty key component");
    if (!cur->is_object()) *cur = Json::object();
    if (dot == std::string::npos) {
      (*cur)[key] = value;
      return Status::Ok();
    }
    cur = &(*cur)[key];
    start = dot + 1;
  }
}

Status CheckKnownKeys(const Json& j, const std::vector<std::string>& known,
                      const std::string& where) {
  if (j.is_null()) return Status::Ok();
  if (!j.is_object()) return InvalidArgument(where + ": expected a mapping");
  std::string unknown;
  for (const auto& [k, v] : j.items()) {
    if (std::find(known.begin(), known.end(), k) == known.end()) {
      unknown += (unknown.empty() ? "" : ", ") + k;
    }
  }
  if (unknown.empty()) return Status::Ok();
  std::string list;
  for (const auto& k : known) list += (list.empty() ? "" : ", ") + k;
  return InvalidArgument(where + ": unknown option(s) " + unknown + " (known: " + list + ")");
}

Json BinaryJson(std::string_view bytes) {
  const auto* p = reinterpret_cast<const uint8_t*>(bytes.data());
  return Json::binary(std::vector<uint8_t>(p, p + bytes.size()));
}

Json DoublesJson(const std::vector<double>& v) {
  return BinaryJson(std::string_view(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(double)));
}

Result<std::string> StringFromBinaryJson(const Json& j) {
  if (!j.is_binary()) return InvalidData("expected a byte string");
  const auto& b = j.get_binary();
  return std::string(reinterpret_cast<const char*>(b.data()), b.size());
}

Result<std::vector<double>> DoublesFromBinaryJson(const Json& j) {
  if (!j.is_binary() || j.get_binary().size() % sizeof(double) != 0) {
    return InvalidData("expected a float64 byte string");
  }
  std::vector<double> v(j.get_binary().size() / sizeof(double));
  if (!v.empty()) std::memcpy(v.data(), j.get_binary().data(), v.size() * sizeof(double));
  return v;
}

}  // namespace lastcot
