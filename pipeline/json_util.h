// JSON helpers. lastcot keeps recipes and options as nlohmann::json internally (recipes are YAML
// on disk), so that effective options can be written into every manifest as they were used.
// nlohmann::json objects are sorted maps, so Dump() is canonical: equal values, equal bytes.
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/status.h"

namespace lastcot {

using Json = nlohmann::json;

// Parses YAML text (or JSON, a YAML subset) into JSON. Scalars that YAML would resolve as
// booleans, integers or floats become those JSON types; everything else stays a string.
Result<Json> ParseYaml(const std::string& text, const std::string& what);
Result<Json> LoadYamlFile(const std::string& path);
Result<Json> LoadJsonFile(const std::string& path);
// Pretty JSON with a trailing newline, deterministic.
std::string DumpJson(const Json& j);
// Applies "a.b.c=value" (value parsed as YAML) to j, creating objects on the way.
Status ApplyOverride(Json* j, const std::string& assignment);

// Options parsing helpers: reject keys an options struct does not know, naming them.
Status CheckKnownKeys(const Json& j, const std::vector<std::string>& known, const std::string& where);

template <typename T>
Status GetOptional(const Json& j, const std::string& key, T* out, const std::string& where) {
  if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) return Status::Ok();
  try {
    *out = j.at(key).get<T>();
  } catch (const std::exception& e) {
    return InvalidArgument(where + "." + key + ": " + e.what());
  }
  return Status::Ok();
}

}  // namespace lastcot
