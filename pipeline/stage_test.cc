#include "pipeline/stage.h"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

namespace lastcot {
namespace {
namespace fs = std::filesystem;

class RecipeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("lastcot_stage_test_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    recipe_ = (dir_ / "r.yaml").string();
    std::ofstream(recipe_) << "name: t\n"
                              "keyframes: {policy: stride, stride: 2}\n"
                              "pointcloud:\n  crop: null\n  num_points: 64\n"
                              "validate: ~\n"
                              "encode: {visual: {model: m.pt}}\n";
  }
  void TearDown() override { fs::remove_all(dir_); }
  Result<Json> Load(std::vector<std::string> overrides) {
    CommonOptions o;
    o.workspace = (dir_ / "ws").string();
    o.recipe = recipe_;
    o.overrides = std::move(overrides);
    return LoadRecipe(o);
  }
  fs::path dir_;
  std::string recipe_;
};

TEST_F(RecipeTest, NullSectionIsNoSection) {
  // In the YAML (validate: ~) and from --set: the section is gone, so its stage does not run.
  Json r = Load({"encode=null", "pointcloud.num_points=128"}).value();
  EXPECT_FALSE(r.contains("validate"));
  EXPECT_FALSE(r.contains("encode"));
  ASSERT_TRUE(r.contains("pointcloud"));
  EXPECT_EQ(r["pointcloud"]["num_points"], 128);
  // Inside a section null keeps its own meaning (pointcloud.crop: null = no crop).
  ASSERT_TRUE(r["pointcloud"].contains("crop"));
  EXPECT_TRUE(r["pointcloud"]["crop"].is_null());
  // `~` in --set is YAML's null too; a later --set brings a section back.
  r = Load({"pointcloud=~", "encode=null", "encode.visual.model=x.pt"}).value();
  EXPECT_FALSE(r.contains("pointcloud"));
  EXPECT_EQ(r["encode"]["visual"]["model"], "x.pt");
  EXPECT_EQ(r["keyframes"]["stride"], 2);
}

// The outcome line a stage executable writes for lastcot-run (LASTCOT_OUTCOME_FD).
TEST(OutcomeTest, ExitCodeForWritesTheOutcomeLineToTheParentsFd) {
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    ::close(fds[0]);
    ::setenv(kOutcomeFdEnv, std::to_string(fds[1]).c_str(), 1);
    ::_exit(ExitCodeFor(StageOutcome{.skipped = true, .processed = 7, .failed = 2}));
  }
  ::close(fds[1]);
  std::string line;
  char buf[256];
  for (ssize_t n; (n = ::read(fds[0], buf, sizeof(buf))) > 0;) line.append(buf, n);
  ::close(fds[0]);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  EXPECT_EQ(WEXITSTATUS(status), kExitEpisodesFailed);
  StageOutcome o = ParseOutcome(line).value();
  EXPECT_TRUE(o.skipped);
  EXPECT_EQ(o.processed, 7);
  EXPECT_EQ(o.failed, 2);
  EXPECT_FALSE(o.gate_failed);
  EXPECT_FALSE(ParseOutcome("").ok());
  EXPECT_FALSE(ParseOutcome("{\"skipped\": true}").ok());
}

}  // namespace
}  // namespace lastcot
