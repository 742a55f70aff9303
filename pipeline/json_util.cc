#include "pipeline/json_util.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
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

Result<Json> ParseYaml(const std::string& text, const std::string& what) {
  try {
    return NodeToJson(YAML::Load(text));
  } catch (const YAML::Exception& e) {
    return InvalidArgument(what + ": YAML error: " + e.what());
  }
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

std::string DumpJson(const Json& j) { return j.dump(2) + "\n"; }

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

}  // namespace lastcot
