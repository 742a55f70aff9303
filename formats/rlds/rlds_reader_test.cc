#include "formats/rlds/rlds_reader.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <thread>

#include "example.pb.h"
#include "pipeline/tfrecord.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

const std::string kBridgeDir = std::string(LASTCOT_SHARED_DATA) + "/rlds/bridge_debug/1.0.0";
const std::string kBridgeShard = kBridgeDir + "/bridge_dataset-train.tfrecord-00000-of-00001";

Result<std::unique_ptr<EpisodeReader>> MakeReader(const Json& options) {
  return RldsReaderRegistration().create(options);
}

std::vector<RawItem> AllItems(const EpisodeReader& reader, const std::string& input) {
  std::vector<RawItem> items;
  auto cursor = reader.Open(input);
  EXPECT_TRUE(cursor.ok()) << cursor.status().message();
  if (!cursor.ok()) return items;
  while (true) {
    auto item = (*cursor)->Next();
    EXPECT_TRUE(item.ok()) << item.status().message();
    if (!item.ok() || !item->has_value()) break;
    items.push_back(std::move(**item));
  }
  return items;
}

// --- An independent decoder for the check against the real file: a hand-written protobuf wire
// parser that shares no code with the reader (nor with the generated classes).
struct Wire {
  const unsigned char* p;
  const unsigned char* end;
  uint64_t Varint() {
    uint64_t v = 0;
    for (int s = 0; p < end; s += 7) {
      const unsigned char c = *p++;
      v |= uint64_t{c & 0x7fu} << s;
      if (c < 0x80) break;
    }
    return v;
  }
  // Calls fn(field, bytes) for every length-delimited field; skips the others.
  template <typename Fn>
  void Each(Fn fn) {
    while (p < end) {
      const uint64_t tag = Varint();
      switch (tag & 7) {
        case 0:
          Varint();
          break;
        case 1:
          p += 8;
          break;
        case 5:
          p += 4;
          break;
        case 2: {
          const uint64_t n = Varint();
          fn(static_cast<int>(tag >> 3), std::string_view(reinterpret_cast<const char*>(p), n));
          p += n;
          break;
        }
        default:
          return;  // groups: not used by tf.train.Example
      }
    }
  }
};

Wire WireOf(std::string_view s) {
  const auto* p = reinterpret_cast<const unsigned char*>(s.data());
  return {p, p + s.size()};
}

// The packed float values of feature `key` in a serialised tf.train.Example.
std::vector<float> RawFloats(const std::string& example, const std::string& key) {
  std::vector<float> out;
  WireOf(example).Each([&](int, std::string_view features) {  // Example.features
    WireOf(features).Each([&](int, std::string_view entry) {  // map entry
      std::string k;
      std::string_view value;
      WireOf(entry).Each([&](int f, std::string_view v) {
        if (f == 1)
          k = v;
        else
          value = v;
      });
      if (k != key) return;
      WireOf(value).Each([&](int kind, std::string_view list) {  // Feature.float_list = 2
        if (kind != 2) return;
        WireOf(list).Each([&](int, std::string_view packed) {
          for (size_t i = 0; i + 4 <= packed.size(); i += 4) {
            float x;
            std::memcpy(&x, packed.data() + i, 4);
            out.push_back(x);
          }
        });
      });
    });
  });
  return out;
}

TEST(RldsRealDataTest, BridgeSample) {
  if (!fs::exists(kBridgeShard)) GTEST_SKIP() << "real Bridge sample not found at " << kBridgeDir;
  auto reader = MakeReader({{"state", "steps/observation/state"}, {"control_rate_hz", 5}});
  ASSERT_TRUE(reader.ok()) << reader.status().message();
  std::vector<RawItem> items = AllItems(**reader, kBridgeDir);
  ASSERT_EQ(items.size(), 25u);
  for (size_t i = 0; i < items.size(); ++i) {
    const RawItem& item = items[i];
    SCOPED_TRACE(item.episode_hint);
    EXPECT_EQ(item.ordinal, static_cast<int64_t>(i));
    EXPECT_EQ(item.episode_hint, "bridge_dataset/train/00000/" + std::to_string(i));
    Result<Episode> ep = (*reader)->Decode(item);
    ASSERT_TRUE(ep.ok()) << ep.status().message();
    EXPECT_EQ(ep->id, item.episode_hint);
    EXPECT_EQ(ep->dataset, "bridge_dataset");
    EXPECT_EQ(ep->num_steps(), 10);
    EXPECT_EQ(ep->timestamps_s[4], 0.8);
    EXPECT_TRUE(ep->timestamps_synthetic);
    EXPECT_EQ(ep->provenance.reader, "rlds");
    EXPECT_EQ(ep->provenance.source_file, kBridgeShard);
    EXPECT_EQ(ep->provenance.record_index, static_cast<int64_t>(i));
    ASSERT_EQ(ep->state.cols(), 7);
    EXPECT_EQ(ep->state.names[0], "state_0");
    EXPECT_EQ(ep->action.cols(), 7);  // steps/action by default
    EXPECT_EQ(ep->action.names[6], "action_6");
    EXPECT_FALSE(ep->instruction.empty());
    EXPECT_FALSE(ep->success.has_value());
    // Default cameras: every Image under steps/observation, named by its last key part.
    ASSERT_EQ(ep->cameras.size(), 4u);
    for (int c = 0; c < 4; ++c) {
      const CameraStream& cam = ep->cameras[c];
      EXPECT_EQ(cam.name, "image_" + std::to_string(c));
      EXPECT_EQ(cam.source_key, "steps/observation/image_" + std::to_string(c));
      EXPECT_EQ(cam.rgb_encoding, "jpeg");
      EXPECT_EQ(cam.width, 64);
      EXPECT_EQ(cam.height, 64);
      ASSERT_EQ(cam.rgb.size(), 10u);
      for (const std::string& jpeg : cam.rgb) {
        ASSERT_GE(jpeg.size(), 2u);
        EXPECT_EQ(static_cast<unsigned char>(jpeg[0]), 0xFF);
        EXPECT_EQ(static_cast<unsigned char>(jpeg[1]), 0xD8);
      }
    }
    // State equals an independent decode of the same record.
    const std::vector<float> raw = RawFloats(item.bytes, "steps/observation/state");
    ASSERT_EQ(raw.size(), 70u);
    for (int64_t k = 0; k < 70; ++k) EXPECT_EQ(ep->state.values[k], static_cast<double>(raw[k]));
  }
  // First row of episode 0 as decoded by a Python script (struct.unpack on the raw record).
  Result<Episode> ep0 = (*reader)->Decode(items[0]);
  ASSERT_TRUE(ep0.ok());
  const float expected[7] = {0.2338147908449173f, 0.11244295537471771f,  0.17504854500293732f,
                             0.1000431627035141f, -0.21381886303424835f, 0.21333792805671692f,
                             1.0008161067962646f};
  for (int c = 0; c < 7; ++c) EXPECT_EQ(ep0->state.at(0, c), static_cast<double>(expected[c]));
  EXPECT_EQ(ep0->instruction.rfind("put cup from counter", 0), 0u) << ep0->instruction;

  // Effective options carry the input-dependent defaults once the input is open.
  const Json eff = (*reader)->EffectiveOptions();
  EXPECT_EQ(eff["dataset"], "bridge_dataset");
  EXPECT_EQ(eff["cameras"]["image_2"], "steps/observation/image_2");
  EXPECT_EQ(eff["language"], "steps/language_instruction");
  EXPECT_EQ(eff["action"]["key"], "steps/action");
  EXPECT_EQ(eff["split"], "train");
}

TEST(RldsRealDataTest, ParallelDecodeMatchesSerial) {
  if (!fs::exists(kBridgeShard)) GTEST_SKIP() << "real Bridge sample not found at " << kBridgeDir;
  auto reader = MakeReader({{"state", {{"key", "steps/observation/state"}, {"indices", {6, 0}}}},
                            {"cameras", {{"primary", "steps/observation/image_0"}}},
                            {"gripper_open", {{"source", "state"}, {"index", 6}}}});
  ASSERT_TRUE(reader.ok()) << reader.status().message();
  const std::vector<RawItem> items = AllItems(**reader, kBridgeShard);  // one file as input
  ASSERT_EQ(items.size(), 25u);
  std::vector<std::vector<double>> serial, parallel(items.size());
  for (const RawItem& item : items) {
    Result<Episode> ep = (*reader)->Decode(item);
    ASSERT_TRUE(ep.ok()) << ep.status().message();
    EXPECT_EQ(ep->state.names, (std::vector<std::string>{"state_6", "state_0"}));
    ASSERT_EQ(ep->cameras.size(), 1u);
    EXPECT_EQ(ep->cameras[0].name, "primary");
    ASSERT_EQ(ep->gripper_open.size(), 10u);
    for (int64_t t = 0; t < 10; ++t) {
      EXPECT_EQ(ep->gripper_open[t], ep->state.at(t, 0) > 0.5 ? 1.0 : 0.0);
    }
    serial.push_back(ep->state.values);
  }
  std::vector<std::thread> threads;
  for (int w = 0; w < 4; ++w) {
    threads.emplace_back([&, w] {
      for (size_t i = w; i < items.size(); i += 4) {
        Result<Episode> ep = (*reader)->Decode(items[i]);
        if (ep.ok()) parallel[i] = ep->state.values;
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(serial, parallel);
}

TEST(RldsRealDataTest, InputFilesSniffAndSplits) {
  if (!fs::exists(kBridgeShard)) GTEST_SKIP() << "real Bridge sample not found at " << kBridgeDir;
  auto reader = MakeReader({{"state", "steps/observation/state"}});
  ASSERT_TRUE(reader.ok());
  auto files = (*reader)->InputFiles(kBridgeDir);
  ASSERT_TRUE(files.ok()) << files.status().message();
  EXPECT_EQ(*files, (std::vector<std::string>{kBridgeShard, kBridgeDir + "/dataset_info.json",
                                              kBridgeDir + "/features.json"}));
  const ReaderRegistration reg = RldsReaderRegistration();
  EXPECT_TRUE(reg.sniff(kBridgeDir));
  EXPECT_TRUE(reg.sniff(kBridgeShard));
  EXPECT_FALSE(reg.sniff(kBridgeDir + "/features.json"));
  EXPECT_FALSE(reg.sniff(fs::temp_directory_path().string()));
  // dataset_info.json lists a "val" split whose shards are not there.
  auto val = MakeReader({{"state", "steps/observation/state"}, {"split", "val"}});
  ASSERT_TRUE(val.ok());
  auto cursor = (*val)->Open(kBridgeDir);
  ASSERT_FALSE(cursor.ok());
  EXPECT_EQ(cursor.status().code(), StatusCode::kNotFound);
  EXPECT_NE(cursor.status().message().find("split 'val' (splits found: train)"), std::string::npos)
      << cursor.status().message();
}

// --- Synthetic datasets written by the test: features.json plus shards of Examples.

constexpr int kSteps = 5;

Json SyntheticFeatures() {
  auto tensor = [](std::vector<std::string> dims, const std::string& dtype,
                   const std::string& cls) {
    return Json{
        {"pythonClassName", "tensorflow_datasets.core.features." + cls},
        {"tensor", {{"shape", {{"dimensions", dims}}}, {"dtype", dtype}, {"encoding", "none"}}}};
  };
  auto dict = [](Json f) {
    return Json{{"pythonClassName", "tensorflow_datasets.core.features.features_dict.FeaturesDict"},
                {"featuresDict", {{"features", std::move(f)}}}};
  };
  Json image = {{"pythonClassName", "tensorflow_datasets.core.features.image_feature.Image"},
                {"image",
                 {{"shape", {{"dimensions", {"4", "6", "3"}}}},
                  {"dtype", "uint8"},
                  {"encodingFormat", "png"}}}};
  Json text = {{"pythonClassName", "tensorflow_datasets.core.features.text_feature.Text"},
               {"text", Json::object()}};
  Json steps = dict(
      {{"is_first", tensor({}, "bool", "scalar.Scalar")},
       {"action", tensor({"2"}, "float32", "tensor_feature.Tensor")},
       {"language_instruction", text},
       {"observation",
        dict({{"state", tensor({"3"}, "float32", "tensor_feature.Tensor")}, {"wrist", image}})}});
  return dict({{"steps",
                {{"pythonClassName", "tensorflow_datasets.core.features.dataset_feature.Dataset"},
                 {"sequence", {{"feature", steps}, {"length", "-1"}}}}},
               {"episode_metadata", dict({{"success", tensor({}, "bool", "scalar.Scalar")}})}});
}

tensorflow::Example SyntheticExample(int episode) {
  tensorflow::Example ex;
  auto& f = *ex.mutable_features()->mutable_feature();
  for (int t = 0; t < kSteps; ++t) {
    f["steps/is_first"].mutable_int64_list()->add_value(t == 0);
    for (int d = 0; d < 2; ++d)
      f["steps/action"].mutable_float_list()->add_value(episode + t * 0.1f + d);
    for (int d = 0; d < 3; ++d) {
      f["steps/observation/state"].mutable_float_list()->add_value(t == 3 ? 0.9f : 0.1f * d);
    }
    f["steps/observation/wrist"].mutable_bytes_list()->add_value("\x89PNG step " +
                                                                 std::to_string(t));
    f["steps/language_instruction"].mutable_bytes_list()->add_value(t == 0 ? "" : "stack blocks");
  }
  f["episode_metadata/success"].mutable_int64_list()->add_value(episode % 2);
  return ex;
}

class RldsSyntheticTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string tmpl = (fs::temp_directory_path() / "rlds_test_XXXXXX").string();
    ASSERT_NE(mkdtemp(tmpl.data()), nullptr);
    dir_ = tmpl;
    std::ofstream(dir_ + "/features.json") << SyntheticFeatures().dump(2);
    std::ofstream(dir_ + "/dataset_info.json") << Json{{"name", "synthetic"}}.dump();
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string Shard(int index, int count = 1) {
    char name[64];
    std::snprintf(name, sizeof(name), "synthetic-train.tfrecord-%05d-of-%05d", index, count);
    return dir_ + "/" + name;
  }

  // Writes the serialised records; returns the byte offset of each record.
  std::vector<size_t> WriteShard(const std::string& path, const std::vector<std::string>& records) {
    std::FILE* f = std::fopen(path.c_str(), "wb");
    TfRecordWriter writer(f);
    std::vector<size_t> offsets;
    size_t at = 0;
    for (const std::string& r : records) {
      offsets.push_back(at);
      EXPECT_TRUE(writer.Write(r).ok());
      at += 16 + r.size();
    }
    std::fclose(f);
    return offsets;
  }

  std::vector<std::string> GoodRecords(int n) {
    std::vector<std::string> out;
    for (int i = 0; i < n; ++i) out.push_back(SyntheticExample(i).SerializeAsString());
    return out;
  }

  void PatchByte(const std::string& path, size_t offset, unsigned char xor_mask) {
    std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekg(offset);
    char c;
    f.get(c);
    f.seekp(offset);
    f.put(static_cast<char>(c ^ xor_mask));
  }

  std::unique_ptr<EpisodeReader> Reader(Json options = Json::object()) {
    if (!options.contains("state")) options["state"] = "steps/observation/state";
    auto r = MakeReader(options);
    EXPECT_TRUE(r.ok()) << r.status().message();
    return r.ok() ? std::move(*r) : nullptr;
  }

  // Decodes record `index` of a one-shard dataset holding `records`; returns the error text.
  std::string DecodeError(const std::vector<std::string>& records, int index,
                          Json options = Json::object()) {
    WriteShard(Shard(0), records);
    auto reader = Reader(options);
    std::vector<RawItem> items = AllItems(*reader, dir_);
    EXPECT_GT(items.size(), static_cast<size_t>(index));
    if (items.size() <= static_cast<size_t>(index)) return "";
    Result<Episode> ep = reader->Decode(items[index]);
    EXPECT_FALSE(ep.ok());
    return ep.ok() ? "" : ep.status().message();
  }

  std::string dir_;
};

#define EXPECT_CONTAINS(haystack, needle) \
  EXPECT_NE(std::string(haystack).find(needle), std::string::npos) << (haystack)

TEST_F(RldsSyntheticTest, DecodesEveryMappedFeature) {
  WriteShard(Shard(0), GoodRecords(2));
  auto reader =
      Reader({{"action", {{"key", "steps/action"}, {"names", {"dx", "dy"}}}},
              {"gripper_open",
               {{"source", "state"}, {"index", 1}, {"threshold", 0.5}, {"open_above", false}}},
              {"success_key", "episode_metadata/success"},
              {"dataset", "synth"}});
  std::vector<RawItem> items = AllItems(*reader, dir_);
  ASSERT_EQ(items.size(), 2u);
  EXPECT_EQ(items[1].episode_hint, "synth/train/00000/1");
  Result<Episode> ep = reader->Decode(items[1]);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->dataset, "synth");
  EXPECT_EQ(ep->num_steps(), kSteps);
  EXPECT_EQ(ep->timestamps_s[3], 3.0);  // rate unknown: step index
  EXPECT_EQ(ep->state.names, (std::vector<std::string>{"state_0", "state_1", "state_2"}));
  EXPECT_EQ(ep->action.names, (std::vector<std::string>{"dx", "dy"}));
  EXPECT_FLOAT_EQ(ep->action.at(2, 1), 1 + 0.2f + 1);
  EXPECT_EQ(ep->instruction, "stack blocks");  // step 0's is empty
  EXPECT_EQ(ep->gripper_open, (std::vector<double>{1, 1, 1, 0, 1}));
  ASSERT_TRUE(ep->success.has_value());
  EXPECT_TRUE(*ep->success);
  ASSERT_EQ(ep->cameras.size(), 1u);
  EXPECT_EQ(ep->cameras[0].name, "wrist");
  EXPECT_EQ(ep->cameras[0].rgb_encoding, "png");
  EXPECT_EQ(ep->cameras[0].width, 6);
  EXPECT_EQ(ep->cameras[0].height, 4);
  EXPECT_EQ(ep->cameras[0].rgb[2], "\x89PNG step 2");
}

TEST_F(RldsSyntheticTest, TruncatedShard) {
  const std::string path = Shard(0);
  std::vector<size_t> offsets = WriteShard(path, GoodRecords(3));
  fs::resize_file(path, offsets[2] + 30);
  auto reader = Reader();
  std::vector<RawItem> items = AllItems(*reader, dir_);
  ASSERT_EQ(items.size(), 3u);
  EXPECT_TRUE(reader->Decode(items[0]).ok());
  EXPECT_TRUE(reader->Decode(items[1]).ok());
  Result<Episode> bad = reader->Decode(items[2]);
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), StatusCode::kDataLoss);
  EXPECT_CONTAINS(bad.status().message(), "file " + path);
  EXPECT_CONTAINS(bad.status().message(), "episode synthetic/train/00000/2");
  EXPECT_CONTAINS(bad.status().message(), "truncated");
}

TEST_F(RldsSyntheticTest, PayloadCrcErrorCostsOneEpisodeOnly) {
  const std::string path = Shard(0);
  std::vector<size_t> offsets = WriteShard(path, GoodRecords(4));
  PatchByte(path, offsets[1] + 12 + 20, 0x10);  // inside record 1's payload
  auto reader = Reader();
  std::vector<RawItem> items = AllItems(*reader, dir_);
  ASSERT_EQ(items.size(), 4u);
  for (int i : {0, 2, 3}) {
    Result<Episode> ep = reader->Decode(items[i]);
    ASSERT_TRUE(ep.ok()) << ep.status().message();
    EXPECT_EQ(ep->id, "synthetic/train/00000/" + std::to_string(i));
  }
  Result<Episode> bad = reader->Decode(items[1]);
  ASSERT_FALSE(bad.ok());
  EXPECT_CONTAINS(bad.status().message(), "file " + path);
  EXPECT_CONTAINS(bad.status().message(), "episode synthetic/train/00000/1");
  EXPECT_CONTAINS(bad.status().message(), "payload CRC mismatch");
}

TEST_F(RldsSyntheticTest, FlippedCrcByteOfLengthEndsThatShardOnly) {
  const std::string first = Shard(0, 2);
  std::vector<size_t> offsets = WriteShard(first, GoodRecords(3));
  WriteShard(Shard(1, 2), GoodRecords(2));
  PatchByte(first, offsets[1] + 9, 0x01);  // record 1's length CRC
  auto reader = Reader();
  std::vector<RawItem> items = AllItems(*reader, dir_);
  // Record 0, the failed record 1 (the rest of that shard is unreachable), then shard 1.
  ASSERT_EQ(items.size(), 4u);
  EXPECT_TRUE(items[0].read_status.ok());
  Result<Episode> bad = reader->Decode(items[1]);
  ASSERT_FALSE(bad.ok());
  EXPECT_CONTAINS(bad.status().message(), "file " + first);
  EXPECT_CONTAINS(bad.status().message(), "episode synthetic/train/00000/1");
  EXPECT_CONTAINS(bad.status().message(), "length CRC mismatch");
  EXPECT_EQ(items[2].episode_hint, "synthetic/train/00001/0");
  EXPECT_EQ(items[3].ordinal, 3);
  EXPECT_TRUE(reader->Decode(items[3]).ok());
}

TEST_F(RldsSyntheticTest, MissingFeature) {
  std::vector<std::string> records = GoodRecords(2);
  tensorflow::Example ex = SyntheticExample(1);
  ex.mutable_features()->mutable_feature()->erase("steps/action");
  records[1] = ex.SerializeAsString();
  const std::string msg = DecodeError(records, 1);
  EXPECT_CONTAINS(msg, "file " + Shard(0) + ": record 1: episode synthetic/train/00000/1: ");
  EXPECT_CONTAINS(msg, "missing feature 'steps/action'");
}

TEST_F(RldsSyntheticTest, WrongFeatureLength) {
  tensorflow::Example ex = SyntheticExample(0);
  (*ex.mutable_features()->mutable_feature())["steps/observation/state"]
      .mutable_float_list()
      ->mutable_value()
      ->RemoveLast();
  const std::string msg = DecodeError({ex.SerializeAsString()}, 0);
  EXPECT_CONTAINS(msg, "file " + Shard(0));
  EXPECT_CONTAINS(msg, "episode synthetic/train/00000/0");
  EXPECT_CONTAINS(msg,
                  "feature 'steps/observation/state': expected 15 values (5 steps x 3), got 14");
}

TEST_F(RldsSyntheticTest, WrongImageCount) {
  tensorflow::Example ex = SyntheticExample(0);
  (*ex.mutable_features()->mutable_feature())["steps/observation/wrist"]
      .mutable_bytes_list()
      ->add_value("extra");
  const std::string msg = DecodeError({ex.SerializeAsString()}, 0);
  EXPECT_CONTAINS(msg, "feature 'steps/observation/wrist': expected 5 values");
}

TEST_F(RldsSyntheticTest, WrongDtype) {
  tensorflow::Example ex = SyntheticExample(0);
  tensorflow::Feature& f = (*ex.mutable_features()->mutable_feature())["steps/action"];
  f.Clear();
  for (int i = 0; i < 2 * kSteps; ++i) f.mutable_int64_list()->add_value(i);
  const std::string msg = DecodeError({ex.SerializeAsString()}, 0);
  EXPECT_CONTAINS(msg, "episode synthetic/train/00000/0");
  EXPECT_CONTAINS(msg,
                  "feature 'steps/action': features.json declares float32 (float_list), "
                  "the record has int64_list");
}

TEST_F(RldsSyntheticTest, PoseStateBecomesLast0XyzEuler) {
  // A 7-value pose feature (x, y, z, qx, qy, qz, qw): a turn of -pi/2 about z at step 1.
  Json features = SyntheticFeatures();
  Json& obs = features["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]
                      ["features"]["observation"]["featuresDict"]["features"];
  obs["pose"] = obs["state"];
  obs["pose"]["tensor"]["shape"]["dimensions"] = {"7"};
  std::ofstream(dir_ + "/features.json") << features.dump(2);
  tensorflow::Example ex = SyntheticExample(0);
  const float s45 = static_cast<float>(std::sqrt(0.5));
  for (int t = 0; t < kSteps; ++t) {
    const std::vector<float> v = t == 1 ? std::vector<float>{1, 2, 3, 0, 0, -s45, s45}
                                        : std::vector<float>{0.5f, 0, 0, 0, 0, 0, 1};
    for (float x : v) {
      (*ex.mutable_features()->mutable_feature())["steps/observation/pose"]
          .mutable_float_list()
          ->add_value(x);
    }
  }
  WriteShard(Shard(0), {ex.SerializeAsString()});
  auto reader =
      Reader({{"state", {{"key", "steps/observation/pose"}, {"pose", "pos_quat_xyzw"}}}});
  std::vector<RawItem> items = AllItems(*reader, dir_);
  Result<Episode> ep = reader->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->state.names, (std::vector<std::string>{"pose_x", "pose_y", "pose_z",
                                                       "pose_euler_x", "pose_euler_y",
                                                       "pose_euler_z"}));
  EXPECT_NEAR(ep->state.at(1, 0), 1, 1e-6);
  EXPECT_NEAR(ep->state.at(1, 5), 1.5 * M_PI, 1e-6);  // -pi/2 wrapped to [0, 2 pi)
  EXPECT_NEAR(ep->state.at(0, 0), 0.5, 1e-6);
  EXPECT_NEAR(ep->state.at(0, 5), 0, 1e-12);
  EXPECT_EQ(reader->EffectiveOptions()["state"]["pose"], "pos_quat_xyzw");
  // A pose layout that the selected values do not fit is an error naming the option.
  auto bad = Reader({{"state", {{"key", "steps/observation/state"}, {"pose", "matrix"}}}});
  Result<std::unique_ptr<ItemCursor>> e = bad->Open(dir_);
  ASSERT_FALSE(e.ok());
  EXPECT_CONTAINS(e.status().message(), "state.pose: matrix needs 16 values");
}

TEST_F(RldsSyntheticTest, NanInState) {
  tensorflow::Example ex = SyntheticExample(0);
  (*ex.mutable_features()->mutable_feature())["steps/observation/state"]
      .mutable_float_list()
      ->mutable_value()
      ->Set(4 * 3 + 2, std::numeric_limits<float>::quiet_NaN());
  const std::string msg = DecodeError({ex.SerializeAsString()}, 0);
  EXPECT_CONTAINS(msg, "file " + Shard(0) + ": record 0: episode synthetic/train/00000/0: ");
  EXPECT_CONTAINS(msg, "step 4: steps/observation/state[2] is NaN");
}

TEST_F(RldsSyntheticTest, InfInAction) {
  tensorflow::Example ex = SyntheticExample(0);
  (*ex.mutable_features()->mutable_feature())["steps/action"]
      .mutable_float_list()
      ->mutable_value()
      ->Set(1, -std::numeric_limits<float>::infinity());
  const std::string msg = DecodeError({ex.SerializeAsString()}, 0);
  EXPECT_CONTAINS(msg, "step 0: steps/action[1] is -inf");
}

TEST_F(RldsSyntheticTest, NotAnExample) {
  const std::string msg = DecodeError({std::string("\xff\xff\xff\xff garbage", 12)}, 0);
  EXPECT_CONTAINS(msg, "episode synthetic/train/00000/0");
  EXPECT_CONTAINS(msg, "not a valid tf.train.Example");
}

TEST_F(RldsSyntheticTest, ZeroStepsFailsValidation) {
  tensorflow::Example empty;
  auto& f = *empty.mutable_features()->mutable_feature();
  for (const char* k : {"steps/is_first", "steps/action", "steps/observation/state"}) f[k];
  f["steps/observation/wrist"].mutable_bytes_list();
  f["steps/language_instruction"].mutable_bytes_list();
  const std::string msg = DecodeError({empty.SerializeAsString()}, 0);
  EXPECT_CONTAINS(msg, "file " + Shard(0) + ": record 0: episode synthetic/train/00000/0");
  EXPECT_CONTAINS(msg, "no steps");
}

// Decode() sees whatever bytes passed the CRC: mutated Examples must give an episode or a clean
// error, never a crash or an out-of-range read.
TEST_F(RldsSyntheticTest, MutatedExamplesNeverCrash) {
  auto reader =
      Reader({{"gripper_open", {{"index", 2}}}, {"success_key", "episode_metadata/success"}});
  const std::string good = SyntheticExample(1).SerializeAsString();
  std::mt19937 rng(7);
  int decoded = 0;
  for (int iter = 0; iter < 2000; ++iter) {
    RawItem item;
    item.source_file = Shard(0);
    item.bytes = good;
    if (iter % 3 == 2) {
      item.bytes.resize(rng() % item.bytes.size());
    } else {
      for (int k = 1 + rng() % 3; k > 0; --k) {
        item.bytes[rng() % item.bytes.size()] = static_cast<char>(rng());
      }
    }
    Result<Episode> ep = reader->Decode(item);
    if (ep.ok()) {
      ++decoded;
      EXPECT_TRUE(ep->Validate().ok());
    } else {
      ASSERT_NE(ep.status().message().find("file " + Shard(0) + ": record 0"), std::string::npos)
          << ep.status().message();
    }
  }
  EXPECT_GT(decoded, 0);  // mutations inside image bytes or strings still decode
}

TEST_F(RldsSyntheticTest, OptionErrors) {
  auto unknown = MakeReader({{"state", "steps/observation/state"}, {"camras", Json::object()}});
  ASSERT_FALSE(unknown.ok());
  EXPECT_EQ(unknown.status().code(), StatusCode::kInvalidArgument);
  EXPECT_CONTAINS(unknown.status().message(), "camras");
  auto nested = MakeReader({{"state", {{"key", "steps/observation/state"}, {"idx", {1}}}}});
  ASSERT_FALSE(nested.ok());
  EXPECT_CONTAINS(nested.status().message(), "idx");
  EXPECT_FALSE(MakeReader(Json::object()).ok());  // state is required
  EXPECT_FALSE(MakeReader({{"state", "s"}, {"control_rate_hz", -1}}).ok());
  EXPECT_FALSE(
      MakeReader({{"state", "s"}, {"gripper_open", {{"source", "hand"}, {"index", 0}}}}).ok());
  EXPECT_TRUE(MakeReader({{"state", "s"}, {"format", "rlds"}, {"path", "/x"}}).ok());

  // Errors that need features.json come from Open and name features.json and the option.
  WriteShard(Shard(0), GoodRecords(1));
  for (const auto& [options, needle] : std::vector<std::pair<Json, std::string>>{
           {{{"state", "steps/observation/joints"}},
            "state.key: feature 'steps/observation/joints'"},
           {{{"state", {{"key", "steps/observation/state"}, {"indices", {3}}}}},
            "index 3 is out of range"},
           {{{"state", "steps/language_instruction"}}, "not a numeric per-step feature"},
           {{{"state", "steps/observation/state"}, {"cameras", {{"front", "steps/action"}}}},
            "cameras.front: 'steps/action' is not a per-step Image"},
           {{{"state", "steps/observation/state"}, {"gripper_open", {{"index", 7}}}},
            "gripper_open.index: 7 is out of range"},
           {{{"state", "steps/observation/state"}, {"success_key", "steps/action"}},
            "success_key"}}) {
    auto reader = MakeReader(options);
    ASSERT_TRUE(reader.ok()) << reader.status().message();
    auto cursor = (*reader)->Open(dir_);
    ASSERT_FALSE(cursor.ok()) << options.dump();
    EXPECT_CONTAINS(cursor.status().message(), dir_ + "/features.json");
    EXPECT_CONTAINS(cursor.status().message(), needle);
  }
}

TEST_F(RldsSyntheticTest, MissingFeaturesJson) {
  WriteShard(Shard(0), GoodRecords(1));
  fs::remove(dir_ + "/features.json");
  auto reader = Reader();
  auto cursor = reader->Open(dir_);
  ASSERT_FALSE(cursor.ok());
  EXPECT_CONTAINS(cursor.status().message(), "features.json");
}

}  // namespace
}  // namespace lastcot
