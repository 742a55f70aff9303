// lastcot-run RECIPE --workspace DIR [--input PATH]: runs the recipe's stages in order, each as its
// own executable (lastcot-<stage>, beside this one; tools/stage_process.h), each skipping itself
// when its outputs are up to date for its inputs and options. Changing only the keyframe
// policy or stride re-runs keyframes and assemble; nothing else.
// Exit status: 0 ok, 1 finished but some episodes failed, 2 fatal, 3 the validation gate failed
// (recipes with a validate: section; the stages after validate do not run).
//
// lastcot-run RECIPE -w DIR --slurm [--num-shards N] [--sbatch-args "..."] [--wait]: the same
// stages, submitted as a chain of Slurm jobs (tools/run_slurm.h, tools/slurm/README.md).
#include <CLI/CLI.hpp>

#include <algorithm>

#include "pipeline/log.h"
#include "pipeline/stage.h"
#include "tools/run_slurm.h"
#include "tools/stage_process.h"

namespace lastcot {
namespace {

// The stages this recipe runs, in order, and every stage this build knows (`all`). The one
// decision both modes share: run here, or submit as a Slurm job chain (--slurm).
Result<std::vector<std::string>> PlanStages(const Json& recipe_json, std::vector<std::string>* all_out) {
  const Json* recipe = &recipe_json;
  // Every stage this build has, in run order: calibrate (cameras registered to the robot) after
  // ingest, before anything reads extrinsics; geometry (predicted depth) right after keyframes,
  // the frames it predicts; validate after keyframes (it checks their count and spacing) and
  // before anything spends compute on the data; pointcloud before encode
  // (geometric latents read its clouds); encode before tokenize and assemble.
  std::vector<std::string> all = {"ingest", "keyframes"};
#if defined(LASTCOT_HAVE_CALIBRATE)
  all.push_back("calibrate");
#endif
#if defined(LASTCOT_HAVE_GEOMETRY)
  all.push_back("geometry");
#endif
#if defined(LASTCOT_HAVE_VALIDATE)
  all.push_back("validate");
#endif
#if defined(LASTCOT_HAVE_POINTCLOUD)
  all.push_back("pointcloud");
#endif
#if defined(LASTCOT_HAVE_ENCODE)
  all.push_back("encode");
#endif
  all.insert(all.end(), {"tokenize", "assemble"});
  // The optional stages run only for recipes with their section (pointcloud needs depth, encode
  // models; `--set <section>=null` removes a section).
  std::vector<std::string> stages;
  for (const std::string& s : all) {
    const bool optional =
        s == "calibrate" || s == "geometry" || s == "validate" || s == "pointcloud" ||
        s == "encode";
    if (!optional || recipe->contains(s)) stages.push_back(s);
  }
  if (recipe->contains("stages")) stages = recipe->at("stages").get<std::vector<std::string>>();
  for (const std::string& s : stages) {
    if (std::find(all.begin(), all.end(), s) == all.end()) {
      std::string known;
      for (const std::string& k : all) known += (known.empty() ? "" : ", ") + k;
      return InvalidArgument("recipe lists unknown stage '" + s + "' (known: " + known + ")");
    }
  }
  if (all_out) *all_out = all;
  return stages;
}

// Runs the stages here, one child process each, in order. A stage that exits 2 (it logged why),
// dies of a signal or fails the validation gate (3) stops the run; one whose episodes partly
// failed (1) does not: the later stages convert the episodes that did.
int RunLocally(const CommonOptions& common, const std::string& input,
               const std::vector<std::string>& stages) {
  Result<std::string> tools = ToolsDir();
  if (!tools.ok()) {
    LogError("lastcot-run: " + tools.status().message());
    return kExitFatal;
  }
  int64_t failed = 0;
  int ran = 0, skipped = 0;
  for (const std::string& s : stages) {
    std::vector<std::string> argv = {*tools + "/lastcot-" + s, "--workspace", common.workspace};
    for (std::vector<std::string> more : {StageArgs(common, input, s), CommonStageArgs(common)}) {
      argv.insert(argv.end(), more.begin(), more.end());
    }
    Result<Spawned> child = Spawn(argv, SpawnCapture::kOutcome);
    if (!child.ok()) {
      LogError("lastcot-run: stage " + s + ": " + child.status().message() +
               " (build the stage executables)");
      return kExitFatal;
    }
    if (child->exit_code == kExitGateFailed) {
      LogError("lastcot-run: the validation gate failed (DIR/validate/report.html); the later "
               "stages did not run");
      return kExitGateFailed;
    }
    if (child->exit_code != kExitOk && child->exit_code != kExitEpisodesFailed) {
      LogError("lastcot-run: stage " + s + " " +
               (child->signal != 0 ? "was killed by signal " + std::to_string(child->signal)
                                   : "exited " + std::to_string(child->exit_code)) +
               "; the later stages did not run");
      return kExitFatal;
    }
    Result<StageOutcome> r = ParseOutcome(child->out);
    if (!r.ok()) {
      LogError("lastcot-run: stage " + s + " exited " + std::to_string(child->exit_code) +
               " without reporting its outcome: " + r.status().message());
      return kExitFatal;
    }
    r->skipped ? ++skipped : ++ran;
    failed = std::max(failed, r->failed);
  }
  LogInfo("lastcot-run: " + std::to_string(ran) + " stage(s) ran, " + std::to_string(skipped) +
          " up to date; " + std::to_string(failed) + " episode(s) failed");
  return failed > 0 ? kExitEpisodesFailed : kExitOk;
}

}  // namespace
}  // namespace lastcot

int main(int argc, char** argv) {
  using namespace lastcot;
  CLI::App app{"lastcot-run: run a recipe's stages in order (ingest, keyframes, calibrate, geometry, validate, "
               "pointcloud, encode, tokenize, assemble: those the recipe has), each skipped when "
               "up to date"};
  CommonOptions common;
  std::string recipe_path, input;
  SlurmOptions slurm;
  app.add_option("recipe", recipe_path, "recipe YAML (configs/*.yaml)")->required();
  app.add_option("--workspace,-w", common.workspace, "workspace directory")->required();
  app.add_option("--input,-i", input, "input dataset path (default: the recipe's input.path)");
  app.add_option("--set", common.overrides, "override a recipe value, e.g. --set keyframes.stride=4");
  app.add_option("--threads,-j", common.threads, "worker threads (0 = all cores)");
  app.add_flag("--force", common.force, "run every stage even when up to date");
  app.add_flag("--quiet,-q", common.quiet, "print warnings and errors only");
  app.add_flag("--slurm", slurm.enabled,
               "submit the stages as a chain of Slurm jobs (sbatch) instead of running them here");
  app.add_option("--num-shards", slurm.num_shards,
                 "with --slurm: run each stage as a job array of N tasks and a reduce job")
      ->check(CLI::PositiveNumber);
  app.add_option("--sbatch-args", slurm.sbatch_args,
                 "with --slurm: extra sbatch options for every job, e.g. \"--partition=cpu "
                 "--time=1:00:00\" (split on spaces, quotes group; no shell)");
  app.add_option("--sbatch-script", slurm.script,
                 "with --slurm: the batch script (default: slurm/stage.sbatch beside lastcot-run)");
  app.add_flag("--wait", slurm.wait, "with --slurm: wait for the last job and exit with its outcome");
  // `--sbatch-args "--partition=cpu"`: a value that starts with "--" reads to CLI11 as the next
  // option, so the pair is joined into `--sbatch-args=...` first.
  std::vector<std::string> joined;
  for (int i = 0; i < argc; ++i) {
    if (std::string(argv[i]) == "--sbatch-args" && i + 1 < argc) {
      joined.push_back(std::string("--sbatch-args=") + argv[++i]);
    } else {
      joined.push_back(argv[i]);
    }
  }
  std::vector<char*> joined_argv;
  for (std::string& a : joined) joined_argv.push_back(a.data());
  joined_argv.push_back(nullptr);
  const int joined_argc = static_cast<int>(joined.size());
  CLI11_PARSE(app, joined_argc, joined_argv.data());
  SetLogQuiet(common.quiet);
  common.recipe = recipe_path;
  if (!slurm.enabled && (slurm.num_shards != 1 || !slurm.sbatch_args.empty() || slurm.wait ||
                         !slurm.script.empty())) {
    LogError("--num-shards, --sbatch-args, --sbatch-script and --wait go with --slurm");
    return kExitFatal;
  }

  Result<Json> recipe = LoadRecipe(common);
  if (!recipe.ok()) {
    LogError(recipe.status().ToString());
    return kExitFatal;
  }
  if (Status s = SaveRecipe(common.workspace, *recipe); !s.ok()) {
    LogError(s.ToString());
    return kExitFatal;
  }
  Result<std::vector<std::string>> planned = PlanStages(*recipe, nullptr);
  if (!planned.ok()) {
    LogError(planned.status().message());
    return kExitFatal;
  }
  const std::vector<std::string>& stages = *planned;
  if (slurm.enabled) return RunOnSlurm(common, input, stages, slurm);
  return RunLocally(common, input, stages);
}
