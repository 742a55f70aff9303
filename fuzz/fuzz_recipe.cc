// fuzz_recipe: the recipe path. ParseYaml (pipeline/json_util.h: yaml-cpp, then lastcot's YAML ->
// JSON conversion) on the bytes, then the options parsers a recipe reaches, each given the
// section a recipe would give it and the whole document (so arbitrary documents reach every
// parser): keyframes::Options (recipe "keyframes"), tokenize::NormalizeOptions ("tokenize.state",
// "tokenize.action"), tokenize::TokenizerOptions ("tokenize.tokenizer"), AssembleOptions
// ("assemble"), Last0ExportOptions ("assemble.last0"), and the readers' input options
// ("input"): RldsOptions, RosbagOptions, RobomimicOptions, TeleopOptions. Also ApplyOverride with
// a --set built from the input, and DumpJson of every result.
//
// Extra property (keyframes.h): Options::FromJson(ToJson()) succeeds for any Options FromJson
// accepted.
#include <cstdint>
#include <cstdlib>
#include <string>

#include "formats/hdf5/robomimic_reader.h"
#include "formats/hdf5/teleop_reader.h"
#include "formats/last0/last0_export.h"
#include "formats/rlds/rlds_reader.h"
#include "formats/rosbag/rosbag_reader.h"
#include "pipeline/json_util.h"
#include "stages/assemble/assemble_stage.h"
#include "stages/keyframes/keyframes.h"
#include "stages/tokenize/normalize.h"
#include "stages/tokenize/tokenizer.h"

namespace {

using lastcot::Json;

const Json& Section(const Json& j, const char* key) {
  static const Json kNull;
  if (!j.is_object()) return kNull;
  auto it = j.find(key);
  return it == j.end() ? kNull : *it;
}

template <typename Options>
void ParseWithToJson(const Json& j) {
  auto o = Options::FromJson(j);
  if (!o.ok()) {
    if (o.status().message().empty()) std::abort();
    return;
  }
  (void)lastcot::DumpJson(o->ToJson());
}

void ParseAll(const Json& doc) {
  const Json& kf = Section(doc, "keyframes");
  for (const Json* j : {&kf, &doc}) {
    auto o = lastcot::keyframes::Options::FromJson(*j);
    if (o.ok()) {
      const Json back = o->ToJson();
      auto again = lastcot::keyframes::Options::FromJson(back);
      if (!again.ok()) {
        std::fprintf(stderr, "keyframes FromJson(ToJson()) failed: %s\n%s\n",
                     again.status().ToString().c_str(), back.dump().c_str());
        std::abort();
      }
    }
  }
  const Json& tok = Section(doc, "tokenize");
  for (const Json* j : {&Section(tok, "state"), &Section(tok, "action"), &doc}) {
    ParseWithToJson<lastcot::tokenize::NormalizeOptions>(*j);
  }
  for (const Json* j : {&Section(tok, "tokenizer"), &doc}) {
    ParseWithToJson<lastcot::tokenize::TokenizerOptions>(*j);
  }
  const Json& as = Section(doc, "assemble");
  for (const Json* j : {&as, &doc}) ParseWithToJson<lastcot::AssembleOptions>(*j);
  for (const Json* j : {&Section(as, "last0"), &doc}) ParseWithToJson<lastcot::Last0ExportOptions>(*j);
  const Json& in = Section(doc, "input");
  for (const Json* j : {&in, &doc}) {
    ParseWithToJson<lastcot::RldsOptions>(*j);
    ParseWithToJson<lastcot::RosbagOptions>(*j);
    ParseWithToJson<lastcot::RobomimicOptions>(*j);
    ParseWithToJson<lastcot::TeleopOptions>(*j);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  auto doc = lastcot::ParseYaml(text, "fuzz");
  if (!doc.ok()) {
    if (doc.status().message().empty()) std::abort();
    return 0;
  }
  (void)lastcot::DumpJson(*doc);
  ParseAll(*doc);
  // The first line as a --set override (key.path=yaml) applied to the parsed document.
  const std::string first = text.substr(0, text.find('\n'));
  Json j = *doc;
  lastcot::Status s = lastcot::ApplyOverride(&j, first);
  if (s.ok()) ParseAll(j);
  return 0;
}
