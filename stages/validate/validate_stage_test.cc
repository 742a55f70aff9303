// lastcot-validate end to end: clean real data (the Bridge sample shipped in the repo, the shared
// RLBench sample) gives no errors; synthetic teleop HDF5 episodes with one injected defect each
// are named in findings.jsonl and the report with their episode and step; the gate's exit status;
// quarantined episodes are left out of assembly and listed.
#include "stages/validate/validate_stage.h"

#include <gtest/gtest.h>

#include <H5Cpp.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sys/wait.h>

#include "formats/hdf5/hdf5_test_writer.h"
#include "pipeline/files.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
const std::string kRepo = LASTCOT_SOURCE_DIR;
const std::string kRun = std::string(LASTCOT_BINARY_DIR) + "/tools/lastcot-run";
const std::string kRlbench = std::string(LASTCOT_SHARED_DATA) + "/rlbench/reach_target";

class ValidateE2e : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kRun)) GTEST_SKIP() << "lastcot-run not built";
    tmp_ = fs::temp_directory_path() /
           ("lastcot_validate_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(tmp_);
    fs::create_directories(tmp_);
  }
  void TearDown() override { fs::remove_all(tmp_); }
  int Run(const std::string& args) {
    const std::string cmd = "cd " + kRepo + " && " + kRun + " " + args + " 2> " + (tmp_ / "log.txt").string();
    const int rc = std::system(cmd.c_str());
    return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  }
  std::string Log() {
    Result<std::string> s = ReadFileToString((tmp_ / "log.txt").string());
    return s.ok() ? *s : std::string();
  }
  std::vector<Json> Findings(const std::string& ws) {
    std::vector<Json> out;
    std::ifstream in(ws + "/validate/findings.jsonl");
    for (std::string line; std::getline(in, line);) out.push_back(Json::parse(line));
    return out;
  }
  fs::path tmp_;
};

TEST_F(ValidateE2e, CleanBridgeSampleHasNoErrorsOrWarnings) {
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(Run("configs/bridge.yaml --workspace " + ws + " --set validate.gate.max_errors=0"), 0)
      << Log();
  Json m = LoadJsonFile(ws + "/validate/manifest.json").value();
  EXPECT_EQ(m["counts"]["episodes"], 25);
  EXPECT_EQ(m["counts"]["errors"], 0) << DumpJson(Findings(ws));
  EXPECT_EQ(m["counts"]["warnings"], 0) << DumpJson(Findings(ws));
  EXPECT_TRUE(m["gate"]["passed"]);
  Json report = LoadJsonFile(ws + "/validate/report.json").value();
  EXPECT_EQ(report["dataset"]["steps"], 250);
  EXPECT_EQ(report["histograms"]["state"].size(), 7u);
  EXPECT_FALSE(report["diagnostics"]["rows"].empty());
  const std::string html = ReadFileToString(ws + "/validate/report.html").value();
  EXPECT_NE(html.find("<html"), std::string::npos);
  EXPECT_EQ(html.find("http://"), std::string::npos);
  EXPECT_EQ(html.find("https://"), std::string::npos);
  // The assembled dataset is complete: the gate passed, nothing was quarantined.
  Json a = LoadJsonFile(ws + "/assemble/manifest.json").value();
  EXPECT_EQ(a["counts"]["episodes"], 25);
}

// Validate again after the encode stage: stride / keyframe diagnostics of the visual latents
// (the random-weight fixture here) beside the states'.
TEST_F(ValidateE2e, LatentDiagnosticsAfterEncode) {
  if (!fs::exists(std::string(LASTCOT_BINARY_DIR) + "/tools/lastcot-encode")) {
    GTEST_SKIP() << "lastcot-encode not built";
  }
  const std::string ws = (tmp_ / "ws").string();
  const std::string flags =
      " --set encode.visual.model=" + kRepo + "/tests/data/encoders/tiny_random_siglip_aligner.pt" +
      " --set encode.visual.dim=128 --set encode.visual.cameras=[primary]"
      " --set assemble.modalities=[visual,state] --set validate.quarantine=false";
  ASSERT_EQ(Run("configs/bridge.yaml --workspace " + ws + flags), 0) << Log();
  // The first run validated before encode existed; lastcot-validate now sees its latents.
  const std::string validate = std::string(LASTCOT_BINARY_DIR) + "/tools/lastcot-validate";
  ASSERT_EQ(std::system(("cd " + kRepo + " && " + validate + " -q --workspace " + ws).c_str()), 0);
  Json report = LoadJsonFile(ws + "/validate/report.json").value();
  ASSERT_EQ(report["latent_diagnostics"].size(), 1u);
  const Json& d = report["latent_diagnostics"][0];
  EXPECT_EQ(d["modality"], "visual");
  EXPECT_EQ(d["camera"], "primary");
  EXPECT_EQ(d["episodes"], 25);  // the Bridge recipe's stride policy needs every frame
  EXPECT_EQ(d["dims"], 128);
  EXPECT_FALSE(d["standardized"]);
  ASSERT_FALSE(d["rows"].empty());
  EXPECT_EQ(d["rows"][0]["policy"], "stride 1");
  EXPECT_GT(d["rows"][0]["mean_distance"][0].get<double>(), 0.0);
  const std::string html = ReadFileToString(ws + "/validate/report.html").value();
  EXPECT_NE(html.find("visual latents"), std::string::npos);
}

TEST_F(ValidateE2e, CleanRlbenchSampleHasNoErrorsAndCloudPreviews) {
  if (!fs::exists(kRlbench)) GTEST_SKIP() << "RLBench sample not found at " << kRlbench;
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(Run("configs/rlbench.yaml --workspace " + ws + " --input " + kRlbench +
                " --set 'stages=[ingest, keyframes, pointcloud, validate]'"
                " --set validate.gate.max_errors=0"),
            0)
      << Log();
  Json m = LoadJsonFile(ws + "/validate/manifest.json").value();
  EXPECT_EQ(m["counts"]["errors"], 0) << DumpJson(Findings(ws));
  EXPECT_EQ(m["counts"]["warnings"], 0) << DumpJson(Findings(ws));
  Json report = LoadJsonFile(ws + "/validate/report.json").value();
  ASSERT_FALSE(report["episodes"].empty());
  const Json& clouds = report["episodes"][0]["clouds"];
  ASSERT_FALSE(clouds.empty());
  EXPECT_EQ(clouds[0]["step"], 69);  // the keyframe
  EXPECT_GT(clouds[0]["points"].size(), 100u);
  // A crop box away from the scene leaves every cloud empty: named per step.
  ASSERT_EQ(Run("configs/rlbench.yaml --workspace " + ws + " --input " + kRlbench +
                " --set 'stages=[ingest, keyframes, pointcloud, validate]'"
                " --set 'pointcloud.crop.min=[5, 5, 5]' --set 'pointcloud.crop.max=[6, 6, 6]'"),
            0)
      << Log();
  bool found = false;
  for (const Json& f : Findings(ws)) {
    if (f["check"] == "cloud_empty" && f["step"] == 69) found = true;
  }
  EXPECT_TRUE(found) << DumpJson(Findings(ws));
}

// Teleop files (custom key map): x, y state at 10 Hz, delta actions, one 16x16 camera, times.
struct Defects {
  bool nan = false, black = false, jump = false, inconsistent = false, frozen = false;
  bool static_state = false;
  int variant = 0;  // changes the trajectory (distinct episodes)
};

void WriteEpisode(const fs::path& path, const Defects& d) {
  using namespace h5test;
  constexpr int kSteps = 30, kH = 16, kW = 16;
  H5::H5File f(path.string(), H5F_ACC_TRUNC);
  std::vector<double> state, action, t;
  for (int i = 0; i < kSteps; ++i) {
    const double x = d.static_state ? 0.1 : 0.2 * std::sin(0.1 * i + d.variant);
    const double y = d.static_state ? 0.2 : 0.1 * std::cos(0.07 * i + d.variant);
    state.push_back(x);
    state.push_back(y);
    t.push_back(0.1 * i + (d.jump && i >= 12 ? 0.6 : 0.0));
  }
  if (d.nan) state[2 * 17 + 1] = NAN;
  for (int i = 0; i < kSteps; ++i) {
    const int u = std::min(i + 1, kSteps - 1);
    action.push_back(state[2 * u] - state[2 * i] + (d.inconsistent && i == 9 ? 0.05 : 0.0));
    action.push_back(state[2 * u + 1] - state[2 * i + 1]);
  }
  WriteNumbers(f, "state", {kSteps, 2}, state);
  WriteNumbers(f, "action", {kSteps, 2}, action);
  WriteNumbers(f, "t", {kSteps}, t);
  std::vector<uint8_t> px;
  for (int i = 0; i < kSteps; ++i) {
    const int frame = d.frozen && i == 20 ? 19 : i;
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < kW; ++x)
        for (int c = 0; c < 3; ++c) {
          const uint32_t h = (frame * 2654435761u) ^ (y * 40503u + x * 9973u + c * 7u + d.variant * 131u);
          px.push_back(d.black && i == 5 ? 0 : static_cast<uint8_t>(40 + (h >> 7) % 170));
        }
  }
  WriteBytes(f, "rgb", {kSteps, kH, kW, 3}, px);
}

// Ten teleop files, eight with one defect each, and their recipe (gate: max_errors 0).
std::string WriteDefectsInput(const fs::path& tmp_) {
  const fs::path in = tmp_ / "in";
  fs::create_directories(in);
  WriteEpisode(in / "ep00_clean.hdf5", {.variant = 0});
  WriteEpisode(in / "ep01_clean.hdf5", {.variant = 1});
  WriteEpisode(in / "ep02_duplicate.hdf5", {.variant = 0});
  WriteEpisode(in / "ep03_static.hdf5", {.static_state = true, .variant = 3});
  WriteEpisode(in / "ep04_nan.hdf5", {.nan = true, .variant = 4});
  WriteEpisode(in / "ep05_black.hdf5", {.black = true, .variant = 5});
  WriteEpisode(in / "ep06_jump.hdf5", {.jump = true, .variant = 6});
  WriteEpisode(in / "ep07_inconsistent.hdf5", {.inconsistent = true, .variant = 7});
  WriteEpisode(in / "ep08_frozen.hdf5", {.frozen = true, .variant = 8});
  // A duplicate after the episode ingest fails (ep04): ep08_frozen is ordinal 7, not 8.
  WriteEpisode(in / "ep09_duplicate.hdf5", {.variant = 8});
  const std::string recipe = (tmp_ / "defects.yaml").string();
  {
    std::ofstream r(recipe);
    r << "name: defects\n"
         "input:\n"
         "  format: teleop\n"
         "  path: " << in.string() << "\n"
         "  state: [{key: state, names: [x, y]}]\n"
         "  action: {key: action, names: [dx, dy]}\n"
         "  cameras: {front: rgb}\n"
         "  timestamps: {key: t}\n"
         "  control_rate_hz: 10\n"
         "  instruction: push the block\n"
         "keyframes: {policy: stride, stride: 2, horizon: 2, padding: zeros}\n"
         "tokenize: {state: {mode: bounds_q99}, action: {mode: bounds_q99}}\n"
         "assemble: {modalities: [state], cameras: [front], action: {mode: source, chunk: 2}}\n"
         "validate:\n"
         "  action_relation: {kind: delta, state: [x, y], action: [dx, dy]}\n"
         "  quarantine: true\n"
         "  checks: {timestamp_gap: {severity: error}}\n"
         "  gate: {max_errors: 0}\n";
  }
  return recipe;
}

TEST_F(ValidateE2e, InjectedDefectsAreNamedGatedAndQuarantined) {
  const std::string recipe = WriteDefectsInput(tmp_);
  const std::string ws = (tmp_ / "ws").string();
  // Errors (the NaN episode, the timestamp jump) exceed max_errors 0: exit 3, nothing assembled.
  EXPECT_EQ(Run(recipe + " --workspace " + ws), kExitGateFailed) << Log();
  EXPECT_FALSE(fs::exists(ws + "/assemble/manifest.json"));
  const std::vector<Json> findings = Findings(ws);
  auto find = [&](const std::string& check, const std::string& episode) -> Json {
    for (const Json& f : findings) {
      if (f["check"] == check && f["episode"].get<std::string>().find(episode) != std::string::npos) return f;
    }
    return Json();
  };
  const Json nan = find("read_failed", "ep04_nan");
  ASSERT_FALSE(nan.is_null()) << DumpJson(findings);
  EXPECT_EQ(nan["step"], 17);
  EXPECT_EQ(nan["severity"], "error");
  // A duplicate names the first episode by its id; its ordinal (the value) shifts past the
  // episode ingest could not read.
  EXPECT_EQ(find("duplicate_episode", "ep02_duplicate")["message"],
            "states and actions identical to episode ep00_clean (ordinal 0)");
  EXPECT_EQ(find("duplicate_episode", "ep02_duplicate")["value"], 0.0);
  EXPECT_EQ(find("duplicate_episode", "ep09_duplicate")["message"],
            "states and actions identical to episode ep08_frozen (ordinal 7)");
  EXPECT_EQ(find("duplicate_episode", "ep09_duplicate")["value"], 7.0);
  EXPECT_EQ(find("duplicate_episode", "ep09_duplicate")["ordinal"], 8);
  EXPECT_FALSE(find("static_episode", "ep03_static").is_null());
  EXPECT_EQ(find("black_frame", "ep05_black")["step"], 5);
  EXPECT_EQ(find("timestamp_gap", "ep06_jump")["step"], 12);
  EXPECT_EQ(find("action_consistency", "ep07_inconsistent")["step"], 9);
  EXPECT_EQ(find("duplicate_frame", "ep08_frozen")["step"], 20);
  for (const std::string clean : {"ep00_clean", "ep01_clean"}) {
    for (const Json& f : findings) {
      EXPECT_EQ(f["episode"].get<std::string>().find(clean), std::string::npos) << f;
    }
  }
  // The report names them too, with links to the episode sections.
  Json report = LoadJsonFile(ws + "/validate/report.json").value();
  EXPECT_FALSE(report["gate"]["passed"]);
  // The residual distribution per declared pair: 9 readable episodes x 29 transitions.
  const Json& pairs = report["consistency"]["pairs"];
  ASSERT_EQ(pairs.size(), 2u);
  EXPECT_EQ(pairs[0]["action"], "dx");
  EXPECT_EQ(pairs[0]["rows"], 9 * 29);
  EXPECT_NEAR(pairs[0]["max"].get<double>(), 0.05, 1e-9);  // the injected inconsistency
  EXPECT_NEAR(pairs[1]["max"].get<double>(), 0.0, 1e-12);
  const std::string html = ReadFileToString(ws + "/validate/report.html").value();
  for (const char* e : {"ep03_static", "ep05_black", "ep06_jump", "ep07_inconsistent"}) {
    EXPECT_NE(html.find(e), std::string::npos) << e;
  }
  // What is wrong first: the findings table (errors, then warnings by episodes affected), the
  // checks without findings in one collapsed line, then the episode sections, headed by id.
  const size_t table = html.find("<table class=\"findings\">");
  ASSERT_NE(table, std::string::npos);
  const size_t table_end = html.find("</table>", table);
  auto row = [&](const std::string& check) {
    const size_t p = html.find("<tr><td><a href=\"#check-" + check + "\">", table);
    EXPECT_LT(p, table_end) << check << " has no row in the findings table";
    return p;
  };
  EXPECT_LT(row("read_failed"), row("duplicate_episode"));
  EXPECT_LT(row("timestamp_gap"), row("duplicate_episode"));
  EXPECT_LT(row("duplicate_episode"), row("black_frame"));  // 2 episodes before 1
  const size_t clean = html.find("<details class=\"clean\"");
  ASSERT_NE(clean, std::string::npos);
  EXPECT_GT(clean, table_end);
  const std::string line = html.substr(clean, html.find("</summary>", clean) - clean);
  for (const char* c : {"too_short", "limits", "gripper_chatter", "missing_language"}) {
    EXPECT_NE(line.find(c), std::string::npos) << c << " not in " << line;
  }
  EXPECT_EQ(html.find("id=\"check-too_short\""), std::string::npos);
  EXPECT_LT(table, html.find("<section class=\"episode\""));
  EXPECT_NE(html.find("identical to episode ep08_frozen (ordinal 7)"), std::string::npos);
  EXPECT_NE(html.find("<h3>ep09_duplicate</h3>"), std::string::npos);
  // The duplicate is listed in its episode's section too (it is found after the episode's checks).
  bool listed = false;
  for (const Json& ep : report["episodes"]) {
    if (ep["id"] != "ep09_duplicate") continue;
    ASSERT_FALSE(ep["findings"].empty());
    EXPECT_EQ(ep["findings"][0]["check"], "duplicate_episode");
    EXPECT_EQ(ep["warnings"], 1);
    listed = true;
  }
  EXPECT_TRUE(listed);
  // Without the gate the run goes on; assemble leaves the error episode out and lists it.
  ASSERT_EQ(Run(recipe + " --workspace " + ws + " --set validate.gate.max_errors=-1"), 1) << Log();
  Json a = LoadJsonFile(ws + "/assemble/manifest.json").value();
  EXPECT_EQ(a["counts"]["quarantined"], 1);
  EXPECT_EQ(a["counts"]["episodes"], 8);  // 10 files - the NaN one (ingest) - the quarantined one
  ASSERT_EQ(a["quarantined"].size(), 1u);
  EXPECT_EQ(a["quarantined"][0]["episode"], "ep06_jump");
  EXPECT_NE(a["quarantined"][0]["reasons"][0].get<std::string>().find("timestamp_gap"),
            std::string::npos);
}

std::vector<std::string> FilesUnder(const std::string& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) out.push_back(fs::relative(e.path(), dir).string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

void ExpectSameFiles(const std::string& a, const std::string& b) {
  const std::vector<std::string> files = FilesUnder(a);
  EXPECT_EQ(files, FilesUnder(b));
  EXPECT_GE(files.size(), 5u);
  for (const std::string& f : files) {
    EXPECT_EQ(ReadFileToString(a + "/" + f).value(), ReadFileToString(b + "/" + f).value()) << f;
  }
}

// Sharded: each shard checks its episodes, the reduce aggregates them in episode order. A duplicate
// of an episode in another shard, ingest's failures, the residual quantiles, the report and the
// gate come out exactly as in the single run.
TEST_F(ValidateE2e, ShardsThenReduceEqualTheSingleRun) {
  const std::string recipe = WriteDefectsInput(tmp_);
  const std::string single = (tmp_ / "single").string(), sharded = (tmp_ / "sharded").string();
  EXPECT_EQ(Run(recipe + " --workspace " + single + " --set 'stages=[ingest, keyframes, validate]'"),
            kExitGateFailed) << Log();
  EXPECT_EQ(Run(recipe + " --workspace " + sharded + " --set 'stages=[ingest, keyframes]'"),
            kExitEpisodesFailed) << Log();
  const std::string validate =
      "cd " + kRepo + " && " + std::string(LASTCOT_BINARY_DIR) + "/tools/lastcot-validate -q -w ";
  auto sh = [](const std::string& cmd) {
    const int rc = std::system(cmd.c_str());
    return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  };
  // ep00 (ordinal 0) and its duplicate ep02 (ordinal 2) fall in different shards; the reduce
  // names ep00 by its id too (ExpectSameFiles compares findings.jsonl and the report).
  for (int i : {3, 1, 0, 2}) {
    ASSERT_EQ(sh(validate + sharded + " --shard-index " + std::to_string(i) + " --num-shards 4"), 0);
  }
  EXPECT_FALSE(fs::exists(sharded + "/validate/manifest.json"));
  EXPECT_EQ(sh(validate + sharded + " --reduce --num-shards 4"), kExitGateFailed);
  EXPECT_FALSE(fs::exists(sharded + "/validate/shards"));
  ExpectSameFiles(single + "/validate", sharded + "/validate");
  // The recorded gate decides again when up to date, as for the single run.
  EXPECT_EQ(sh(validate + sharded), kExitGateFailed);

  // With point clouds (the shards start mid-way through the pointcloud stage's records).
  if (!fs::exists(kRlbench)) GTEST_SKIP() << "RLBench sample not found at " << kRlbench;
  const std::string rl_single = (tmp_ / "rl_single").string(), rl = (tmp_ / "rl").string();
  for (const std::string& ws : {rl_single, rl}) {
    ASSERT_EQ(Run("configs/rlbench.yaml --workspace " + ws + " --input " + kRlbench +
                  " --set 'stages=[ingest, keyframes, pointcloud]'"), 0) << Log();
  }
  ASSERT_EQ(sh(validate + rl_single), 0);
  for (int i : {1, 0, 2}) {
    ASSERT_EQ(sh(validate + rl + " --shard-index " + std::to_string(i) + " --num-shards 3"), 0);
  }
  ASSERT_EQ(sh(validate + rl + " --reduce --num-shards 3"), 0);
  ExpectSameFiles(rl_single + "/validate", rl + "/validate");
}

}  // namespace
}  // namespace lastcot
