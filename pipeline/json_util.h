// JSON helpers. lastcot keeps recipes and options as nlohmann::json internally (recipes are YAML
// on disk), so that effective options can be written into every manifest as they were used.
// nlohmann::json objects are sorted maps, so Dump() is canonical: equal values, equal bytes.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/status.h"

namespace lastcot {

using Json = nlohmann::json;

// Offset of the first byte that does not belong to well-formed UTF-8 (overlong forms, surrogates
// and code points past U+10FFFF included), or std::string::npos when `s` is valid. JSON can only
// hold UTF-8: nlohmann::json::dump throws on anything else, so text from recipes and datasets is
// checked where it comes in.
size_t InvalidUtf8At(std::string_view s);

// Parses YAML text (or JSON, a YAML subset) into JSON. Strings (keys and values) must be UTF-8:
// an error names the key path and the byte otherwise. Scalars that YAML would resolve as
// booleans, integers or floats become those JSON types; everything else stays a string.
Result<Json> ParseYaml(const std::string& text, const std::string& what);
Result<Json> LoadYamlFile(const std::string& path);
Result<Json> LoadJsonFile(const std::string& path);
// Compact JSON, one line, deterministic. Strings that are not UTF-8 (an error message quoting
// bad input) come out with U+FFFD for the bad bytes instead of an exception.
std::string DumpLine(const Json& j);
// Pretty JSON with a trailing newline, deterministic; bad UTF-8 as in DumpLine.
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

// Raw bytes inside a Json (a CBOR byte string: the shards' intermediate records keep image files
// and float64 arrays exactly and compactly). The From* functions reject anything else.
Json BinaryJson(std::string_view bytes);
Json DoublesJson(const std::vector<double>& v);  // little-endian float64
Result<std::string> StringFromBinaryJson(const Json& j);
Result<std::vector<double>> DoublesFromBinaryJson(const Json& j);

}  // namespace lastcot
