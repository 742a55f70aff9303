// lastcot-run RECIPE --workspace DIR [--input PATH]: runs the recipe's stages in order, skipping
// each stage whose outputs are up to date for its inputs and options. Changing only the keyframe
// policy or stride re-runs keyframes and assemble; nothing else.
// Exit status: 0 ok, 1 finished but some episodes failed, 2 fatal, 3 the validation gate failed
// (recipes with a validate: section; the stages after validate do not run).
#include <CLI/CLI.hpp>

#include <algorithm>

#include "pipeline/log.h"
#include "pipeline/stage.h"
#include "stages/assemble/assemble_stage.h"
#include "stages/ingest/ingest_stage.h"
#include "stages/keyframes/keyframes_stage.h"
#include "stages/tokenize/tokenize_stage.h"
#if defined(LASTCOT_HAVE_POINTCLOUD)
#include "stages/pointcloud/pointcloud_stage.h"
#endif
#if defined(LASTCOT_HAVE_ENCODE)
#include "stages/encode/encode_stage.h"
#endif
#if defined(LASTCOT_HAVE_VALIDATE)
#include "stages/validate/validate_stage.h"
#endif

int main(int argc, char** argv) {
  using namespace lastcot;
  CLI::App app{"lastcot-run: run a recipe's stages (ingest, keyframes, tokenize, assemble)"};
  CommonOptions common;
  std::string recipe_path, input;
  app.add_option("recipe", recipe_path, "recipe YAML (configs/*.yaml)")->required();
  app.add_option("--workspace,-w", common.workspace, "workspace directory")->required();
  app.add_option("--input,-i", input, "input dataset path (default: the recipe's input.path)");
  app.add_option("--set", common.overrides, "override a recipe value, e.g. --set keyframes.stride=4");
  app.add_option("--threads,-j", common.threads, "worker threads (0 = all cores)");
  app.add_flag("--force", common.force, "run every stage even when up to date");
  app.add_flag("--quiet,-q", common.quiet, "print warnings and errors only");
  CLI11_PARSE(app, argc, argv);
  SetLogQuiet(common.quiet);
  common.recipe = recipe_path;

  Result<Json> recipe = LoadRecipe(common);
  if (!recipe.ok()) {
    LogError(recipe.status().ToString());
    return kExitFatal;
  }
  if (Status s = SaveRecipe(common.workspace, *recipe); !s.ok()) {
    LogError(s.ToString());
    return kExitFatal;
  }
  std::vector<std::string> all = {"ingest", "keyframes", "tokenize", "assemble"};
  std::vector<std::string> stages = all;
#if defined(LASTCOT_HAVE_POINTCLOUD)
  // Runs by default only for recipes that configure it (it needs depth).
  all.insert(all.begin() + 2, "pointcloud");
  if (recipe->contains("pointcloud")) stages = all;
#endif
#if defined(LASTCOT_HAVE_VALIDATE)
  // After keyframes (it checks their count and spacing), before anything spends compute on the
  // data; only for recipes with a validate: section.
  {
    auto pos = std::find(all.begin(), all.end(), "keyframes") + 1;
    all.insert(pos, "validate");
    if (recipe->contains("validate")) {
      auto spos = std::find(stages.begin(), stages.end(), "keyframes") + 1;
      stages.insert(spos, "validate");
    }
  }
#endif
#if defined(LASTCOT_HAVE_ENCODE)
  // After pointcloud (geometric latents read its clouds), before tokenize and assemble.
  {
    auto pos = std::find(all.begin(), all.end(), "tokenize");
    all.insert(pos, "encode");
    if (recipe->contains("encode")) {
      stages.clear();
      for (const std::string& s : all) {
        if (s != "pointcloud" || recipe->contains("pointcloud")) stages.push_back(s);
      }
    }
  }
#endif
  if (recipe->contains("stages")) stages = recipe->at("stages").get<std::vector<std::string>>();
  int64_t failed = 0;
  int ran = 0, skipped = 0;
  for (const std::string& s : stages) {
    if (std::find(all.begin(), all.end(), s) == all.end()) {
      std::string known;
      for (const std::string& k : all) known += (known.empty() ? "" : ", ") + k;
      LogError("recipe lists unknown stage '" + s + "' (known: " + known + ")");
      return kExitFatal;
    }
    Result<StageOutcome> r = s == "ingest"      ? RunIngest(common, *recipe, input)
                             : s == "keyframes" ? RunKeyframes(common, *recipe)
                             : s == "tokenize"  ? RunTokenize(common, *recipe)
#if defined(LASTCOT_HAVE_POINTCLOUD)
                             : s == "pointcloud" ? RunPointcloud(common, *recipe)
#endif
#if defined(LASTCOT_HAVE_ENCODE)
                             : s == "encode"     ? RunEncode(common, *recipe)
#endif
#if defined(LASTCOT_HAVE_VALIDATE)
                             : s == "validate"   ? RunValidate(common, *recipe)
#endif
                                                : RunAssemble(common, *recipe);
    if (!r.ok()) {
      LogError("stage " + s + ": " + r.status().ToString());
      return kExitFatal;
    }
    r->skipped ? ++skipped : ++ran;
    failed = std::max(failed, r->failed);
    if (r->gate_failed) {
      LogError("lastcot-run: the validation gate failed (DIR/validate/report.html); the later "
               "stages did not run");
      return kExitGateFailed;
    }
  }
  LogInfo("lastcot-run: " + std::to_string(ran) + " stage(s) ran, " + std::to_string(skipped) +
          " up to date; " + std::to_string(failed) + " episode(s) failed");
  return failed > 0 ? kExitEpisodesFailed : kExitOk;
}
