// Text that is not UTF-8 must never reach nlohmann::json::dump (it throws): recipes are rejected
// with the key path, episodes fail Validate(), and dumps of error messages replace bad bytes.
// The recipe inputs in fuzz/regressions/fuzz_recipe aborted lastcot before this (fuzz_recipe).
#include "pipeline/json_util.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "pipeline/episode.h"
#include "pipeline/files.h"

namespace lastcot {
namespace {

TEST(Utf8Test, WellFormedAndMalformedSequences) {
  EXPECT_EQ(InvalidUtf8At("plain ascii"), std::string::npos);
  EXPECT_EQ(InvalidUtf8At("caf\xC3\xA9 \xE2\x82\xAC \xF0\x9F\xA4\x96"), std::string::npos);
  EXPECT_EQ(InvalidUtf8At("caf\xE9"), 3u);                 // Latin-1 byte
  EXPECT_EQ(InvalidUtf8At("ab\xC3"), 2u);                  // cut short
  EXPECT_EQ(InvalidUtf8At("\xC0\xAF"), 0u);                // overlong '/'
  EXPECT_EQ(InvalidUtf8At("x\xED\xA0\x80"), 1u);           // surrogate
  EXPECT_EQ(InvalidUtf8At("\xF4\x90\x80\x80"), 0u);        // past U+10FFFF
  EXPECT_EQ(InvalidUtf8At("\x80"), 0u);                    // lone continuation byte
}

TEST(Utf8Test, RecipesThatAreNotUtf8AreErrorsNamingTheKey) {
  Result<Json> r = ParseYaml("name: ok\ninput: {instruction: \"caf\xE9\"}\n", "recipe.yaml");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().ToString().find("recipe.yaml: text that is not valid UTF-8 at "
                                       "input.instruction: byte 3"),
            std::string::npos)
      << r.status().ToString();
  EXPECT_TRUE(ParseYaml("name: \"caf\\xE9\"\n", "r").ok());  // a YAML escape is a code point
  // The inputs fuzz_recipe found: an error, never an abort.
  const std::string dir = std::string(LASTCOT_SOURCE_DIR) + "/fuzz/regressions/fuzz_recipe";
  int seen = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    Result<std::string> text = ReadFileToString(e.path().string());
    ASSERT_TRUE(text.ok());
    Result<Json> j = ParseYaml(*text, e.path().filename().string());
    if (j.ok()) (void)DumpJson(*j);
    EXPECT_FALSE(j.ok()) << e.path();
    ++seen;
  }
  EXPECT_GE(seen, 2);
}

TEST(Utf8Test, DumpsReplaceBadBytesInsteadOfThrowing) {
  const Json j = {{"error", std::string("bad \xE9 byte")}};
  EXPECT_EQ(DumpLine(j), "{\"error\":\"bad \xEF\xBF\xBD byte\"}");
  EXPECT_NE(DumpJson(j).find("\xEF\xBF\xBD"), std::string::npos);
}

TEST(Utf8Test, EpisodesWithNonUtf8TextFailValidation) {
  Episode ep;
  ep.id = "e";
  ep.timestamps_s = {0, 1};
  ep.state = NamedMatrix({"x"}, 2);
  EXPECT_TRUE(ep.Validate().ok());
  ep.instruction = "pick \xFF up";
  Status s = ep.Validate();
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.ToString().find("the instruction is not valid UTF-8 (byte 5)"), std::string::npos)
      << s.ToString();
}

// Camera names end up in file names: "../x" or "a/b" from a recipe or a dataset must never make
// a writer leave its folder.
TEST(EpisodeNamesTest, CameraNamesMustBePlain) {
  Episode ep;
  ep.id = "e";
  ep.timestamps_s = {0};
  ep.state = NamedMatrix({"x"}, 1);
  CameraStream cam;
  cam.name = "wrist_left-2";
  ep.cameras = {cam};
  EXPECT_TRUE(ep.Validate().ok());
  for (const char* bad : {"../../etc", "a/b", "/abs", "..", "front.jpg", "cam era", ""}) {
    ep.cameras[0].name = bad;
    Status s = ep.Validate();
    ASSERT_FALSE(s.ok()) << bad;
    EXPECT_NE(s.ToString().find("is not a plain name"), std::string::npos) << s.ToString();
  }
}

}  // namespace
}  // namespace lastcot
