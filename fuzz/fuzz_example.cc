// fuzz_example: one serialized tf.train.Example (an RLDS episode record) through lastcot's RLDS
// decoding path (formats/rlds: RldsReader::Decode -> DecodeExample -> Episode::ValidateStructure), against
// the fixed features spec of the shipped Bridge sample (tests/data/bridge_debug/1.0.0/
// features.json, read once). Two readers decode every input: the Bridge recipe's options
// (configs/bridge.yaml: two cameras, named state/action, language, gripper_open from action[6])
// and the defaults (every Image feature as a camera, default action/language keys).
//
// The input is the record payload itself (no TFRecord framing: fuzz_tfrecord covers that).
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <string>

#include <google/protobuf/stubs/logging.h>
#include <nlohmann/json.hpp>

#include "formats/rlds/rlds_reader.h"
#include "pipeline/reader.h"

#ifndef LASTCOT_FUZZ_BRIDGE_DIR
#error "LASTCOT_FUZZ_BRIDGE_DIR must name tests/data/bridge_debug/1.0.0"
#endif

namespace {

std::unique_ptr<lastcot::EpisodeReader> MakeReader(const nlohmann::json& options) {
  auto r = lastcot::RldsReaderRegistration().create(options);
  if (!r.ok()) {
    std::fprintf(stderr, "fuzz_example: bad reader options: %s\n", r.status().ToString().c_str());
    std::abort();
  }
  return std::move(*r);
}

struct Readers {
  std::unique_ptr<lastcot::EpisodeReader> bridge = MakeReader(nlohmann::json::parse(R"({
      "split": "train",
      "cameras": {"primary": "steps/observation/image_0",
                  "secondary": "steps/observation/image_1"},
      "state": {"key": "steps/observation/state",
                "names": ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]},
      "action": {"key": "steps/action",
                 "names": ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]},
      "language": "steps/language_instruction",
      "gripper_open": {"source": "action", "index": 6, "threshold": 0.5, "open_above": true},
      "control_rate_hz": 5})"));
  std::unique_ptr<lastcot::EpisodeReader> defaults =
      MakeReader({{"state", {{"key", "steps/observation/state"}, {"indices", {6, 0, 2}}}},
                  {"gripper_open", {{"source", "state"}, {"index", 6}, {"open_above", false}}}});
};

void DecodeWith(const lastcot::EpisodeReader& reader, const std::string& bytes) {
  lastcot::RawItem item;
  // Decode() resolves the layout from the item's folder; the file itself is never opened.
  item.source_file =
      std::string(LASTCOT_FUZZ_BRIDGE_DIR) + "/bridge_dataset-train.tfrecord-00000-of-00001";
  item.record_index = 0;
  item.episode_hint = "fuzz";
  item.bytes = bytes;
  lastcot::Result<lastcot::Episode> ep = reader.Decode(item);
  if (!ep.ok()) {
    if (ep.status().message().empty()) std::abort();
    return;
  }
  // A decoded episode passed ValidateStructure(); its effective options must still be producible.
  (void)reader.EffectiveOptions().dump();
}

}  // namespace

// protobuf logs every invalid-UTF-8 string field it parses (to stderr); that is expected here and
// slows fuzzing down, so its log output is dropped (FATAL still aborts).
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  google::protobuf::SetLogHandler(nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const Readers readers;
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  DecodeWith(*readers.bridge, bytes);
  DecodeWith(*readers.defaults, bytes);
  return 0;
}
