#include "formats/rlds/features_spec.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <string>

namespace lastcot {
namespace {

using Json = nlohmann::json;

Json Tensor(std::vector<std::string> dims, const std::string& dtype) {
  return {{"pythonClassName", "tensorflow_datasets.core.features.tensor_feature.Tensor"},
          {"tensor", {{"shape", {{"dimensions", dims}}}, {"dtype", dtype}, {"encoding", "none"}}}};
}

Json Dict(Json features) {
  return {{"pythonClassName", "tensorflow_datasets.core.features.features_dict.FeaturesDict"},
          {"featuresDict", {{"features", std::move(features)}}}};
}

Json Sequence(Json feature, const std::string& length = "-1") {
  return {{"pythonClassName", "tensorflow_datasets.core.features.dataset_feature.Dataset"},
          {"sequence", {{"feature", std::move(feature)}, {"length", length}}}};
}

TEST(FeaturesSpecTest, RealBridgeFeaturesJson) {
  const std::string path =
      std::string(LASTCOT_SHARED_DATA) + "/rlds/bridge_debug/1.0.0/features.json";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "real Bridge sample not found at " << path;
  Result<FeatureSpecMap> spec = LoadFeaturesJson(path);
  ASSERT_TRUE(spec.ok()) << spec.status().message();
  std::vector<std::string> keys;
  for (const auto& [k, s] : *spec) keys.push_back(k);
  EXPECT_EQ(keys, (std::vector<std::string>{"episode_metadata/episode_id",
                                            "episode_metadata/file_path",
                                            "episode_metadata/has_image_0",
                                            "episode_metadata/has_image_1",
                                            "episode_metadata/has_image_2",
                                            "episode_metadata/has_image_3",
                                            "episode_metadata/has_language",
                                            "steps/action",
                                            "steps/discount",
                                            "steps/is_first",
                                            "steps/is_last",
                                            "steps/is_terminal",
                                            "steps/language_embedding",
                                            "steps/language_instruction",
                                            "steps/observation/image_0",
                                            "steps/observation/image_1",
                                            "steps/observation/image_2",
                                            "steps/observation/image_3",
                                            "steps/observation/state",
                                            "steps/reward"}));
  const FeatureSpec& img = spec->at("steps/observation/image_0");
  EXPECT_EQ(img.kind, FeatureKind::kImage);
  EXPECT_EQ(img.encoding, "jpeg");
  EXPECT_EQ(img.shape, (std::vector<int64_t>{64, 64, 3}));
  EXPECT_TRUE(img.in_steps);
  EXPECT_EQ(img.wire_list(), WireList::kBytes);
  const FeatureSpec& state = spec->at("steps/observation/state");
  EXPECT_EQ(state.kind, FeatureKind::kTensor);
  EXPECT_EQ(state.dtype, "float32");
  EXPECT_EQ(state.ElementSize(), 7);
  EXPECT_EQ(state.wire_list(), WireList::kFloat);
  const FeatureSpec& first = spec->at("steps/is_first");
  EXPECT_EQ(first.kind, FeatureKind::kScalar);
  EXPECT_EQ(first.wire_list(), WireList::kInt64);
  EXPECT_EQ(first.ElementSize(), 1);
  const FeatureSpec& path_f = spec->at("episode_metadata/file_path");
  EXPECT_EQ(path_f.kind, FeatureKind::kText);
  EXPECT_FALSE(path_f.in_steps);
  EXPECT_EQ(spec->at("episode_metadata/episode_id").dtype, "int32");
}

TEST(FeaturesSpecTest, ArbitraryNestingAndTypes) {
  Json image = {{"pythonClassName", "x.Image"},
                {"image", {{"shape", {{"dimensions", {"-1", "-1", "3"}}}}, {"dtype", "uint8"}}}};
  Json obs = Dict({{"deep", Dict({{"joints", Tensor({"2", "3"}, "float64")}})}, {"cam", image}});
  Json label = {{"pythonClassName", "x.ClassLabel"}, {"classLabel", {{"numClasses", "4"}}}};
  Json clip = {{"pythonClassName", "x.Video"}, {"video", Json::object()}};
  Json steps = Dict({{"obs", obs},
                     {"points", Sequence(Tensor({"3"}, "float32"), "5")},
                     {"label", label},
                     {"clip", clip}});
  Json n = {{"pythonClassName", "x.Scalar"},
            {"tensor", {{"shape", Json::object()}, {"dtype", "int64"}}}};
  Json root = Dict({{"steps", Sequence(steps)}, {"meta", Dict({{"n", n}})}});
  Result<FeatureSpecMap> spec = ParseFeaturesJson(root);
  ASSERT_TRUE(spec.ok()) << spec.status().message();
  const FeatureSpec& joints = spec->at("steps/obs/deep/joints");
  EXPECT_TRUE(joints.in_steps);
  EXPECT_EQ(joints.ElementSize(), 6);
  EXPECT_EQ(joints.wire_list(), WireList::kFloat);
  const FeatureSpec& cam = spec->at("steps/obs/cam");
  EXPECT_EQ(cam.encoding, "png");  // TFDS' default
  EXPECT_EQ(cam.ElementSize(), -1);
  // A sequence inside the step sequence is a leading dimension of each step.
  EXPECT_EQ(spec->at("steps/points").shape, (std::vector<int64_t>{5, 3}));
  EXPECT_EQ(spec->at("steps/label").kind, FeatureKind::kScalar);
  EXPECT_EQ(spec->at("steps/label").wire_list(), WireList::kInt64);
  EXPECT_EQ(spec->at("steps/clip").kind, FeatureKind::kOther);
  EXPECT_FALSE(spec->at("meta/n").in_steps);
  EXPECT_EQ(spec->at("meta/n").kind, FeatureKind::kScalar);
}

TEST(FeaturesSpecTest, ErrorsNameTheKey) {
  Json root = Dict({{"steps", Sequence(Dict({{"action", Tensor({"seven"}, "float32")}}))}});
  Result<FeatureSpecMap> spec = ParseFeaturesJson(root);
  ASSERT_FALSE(spec.ok());
  EXPECT_NE(spec.status().message().find("'steps/action'"), std::string::npos)
      << spec.status().message();
  EXPECT_NE(spec.status().message().find("seven"), std::string::npos);
  EXPECT_FALSE(ParseFeaturesJson(Json::array()).ok());
  EXPECT_FALSE(ParseFeaturesJson(Tensor({"3"}, "float32")).ok());
}

TEST(FeaturesSpecTest, DeepNestingIsAnErrorNotACrash) {
  Json node = Tensor({"1"}, "float32");
  for (int i = 0; i < 200; ++i) node = Dict({{"a", std::move(node)}});
  Result<FeatureSpecMap> spec = ParseFeaturesJson(node);
  ASSERT_FALSE(spec.ok());
  EXPECT_NE(spec.status().message().find("nested too deeply"), std::string::npos);
}

}  // namespace
}  // namespace lastcot
