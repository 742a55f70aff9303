// One executable per stage, each runnable alone on a workspace (in lastcot-run's order):
//   lastcot-ingest     --workspace DIR --recipe R [--input PATH]
//   lastcot-keyframes  --workspace DIR [--recipe R] [--set keyframes.policy=stride]
//   lastcot-calibrate  --workspace DIR [--set calibrate.prior=none]
//   lastcot-geometry   --workspace DIR [--set geometry.import.manifest=predictions.jsonl]
//   lastcot-validate   --workspace DIR [--set validate.gate.max_errors=0]
//   lastcot-pointcloud --workspace DIR [--set pointcloud.num_points=2048]
//   lastcot-encode     --workspace DIR [--set encode.device=cuda]
//   lastcot-tokenize   --workspace DIR
//   lastcot-assemble   --workspace DIR
// Each also takes --shard-index I --num-shards N (one shard) and --reduce (merge the shards).
// Exit status: 0 ok, 1 finished but some episodes failed (see the stage manifest), 2 fatal,
// 3 the validation gate failed.
#include <CLI/CLI.hpp>


#include "pipeline/log.h"
#include "pipeline/stage.h"

#if defined(LASTCOT_STAGE_ingest)
#include "stages/ingest/ingest_stage.h"
#define STAGE_NAME "ingest"
#define STAGE_HELP "read a source dataset into canonical episodes in the workspace"
#elif defined(LASTCOT_STAGE_keyframes)
#include "stages/keyframes/keyframes_stage.h"
#define STAGE_NAME "keyframes"
#define STAGE_HELP \
  "choose slow steps and their future steps (keyframe policy peract, peract_clamped, lift3d, or " \
  "a fixed stride)"
#elif defined(LASTCOT_STAGE_tokenize)
#include "stages/tokenize/tokenize_stage.h"
#define STAGE_NAME "tokenize"
#define STAGE_HELP "dataset statistics, normalisation and state tokens"
#elif defined(LASTCOT_STAGE_assemble)
#include "stages/assemble/assemble_stage.h"
#define STAGE_NAME "assemble"
#define STAGE_HELP \
  "write the sharded, interleaved CoT dataset (WebDataset tar shards; LaST0's own layout with " \
  "writers: [..., last0])"
#elif defined(LASTCOT_STAGE_calibrate)
#include "stages/calibrate/calibrate_stage.h"
#define STAGE_NAME "calibrate"
#define STAGE_HELP \
  "register every camera with depth to the robot from the robot itself (URDF meshes, forward " \
  "kinematics, depth), with a verdict per camera"
#elif defined(LASTCOT_STAGE_geometry)
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>

#include "stages/geometry/geometry_stage.h"
#define STAGE_NAME "geometry"
#define STAGE_HELP \
  "predicted depth for cameras without a depth sensor (VGGT-style predictions, imported), in one " \
  "frame and one scale per episode"
#elif defined(LASTCOT_STAGE_pointcloud)
#include "stages/pointcloud/pointcloud_stage.h"
#define STAGE_NAME "pointcloud"
#define STAGE_HELP "point clouds of the selected frames from depth: clean, colour, FPS to N points"
#elif defined(LASTCOT_STAGE_encode) && defined(LASTCOT_ENCODE_TORCH)
#include "stages/encode/encode_stage.h"
#define STAGE_NAME "encode"
#define STAGE_HELP "frozen-encoder latents (SigLIP + Janus aligner, Uni3D) of the selected frames"
#elif defined(LASTCOT_STAGE_encode)
// lastcot-encode: the up-to-date check without libtorch, then lastcot-encode-torch (above).
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>

#include "stages/encode/encode_plan.h"
#define STAGE_NAME "encode"
#define STAGE_HELP "frozen-encoder latents (SigLIP + Janus aligner, Uni3D) of the selected frames"
#elif defined(LASTCOT_STAGE_validate)
#include "stages/validate/validate_stage.h"
#define STAGE_NAME "validate"
#define STAGE_HELP "data-quality checks, quarantine and an HTML report (exit 3: the gate failed)"
#endif

#if (defined(LASTCOT_STAGE_encode) && !defined(LASTCOT_ENCODE_TORCH)) || \
    (defined(LASTCOT_STAGE_geometry) && !defined(LASTCOT_GEOMETRY_TORCH))
// Replaces this process with lastcot-<stage>-torch beside it, on the same command line: the
// stage's half that links libtorch (mapping it costs every process ~0.5 s, so the light half
// runs the up-to-date check first). Returns only when exec failed.
static int ExecTorchTwin(char** argv, const std::string& hint) {
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  const std::string torch_exe = (self.parent_path() / ("lastcot-" STAGE_NAME "-torch")).string();
  argv[0] = const_cast<char*>(torch_exe.c_str());
  ::execv(torch_exe.c_str(), argv);
  lastcot::LogError("lastcot-" STAGE_NAME ": cannot run " + torch_exe + ": " +
                    std::strerror(errno) + hint);
  return lastcot::kExitFatal;
}
#endif

int main(int argc, char** argv) {
  CLI::App app{"lastcot-" STAGE_NAME ": " STAGE_HELP};
  lastcot::CommonOptions common;
  lastcot::AddCommonFlags(&app, &common);
  std::string input;
  lastcot::ShardFlags shard_flags;
  // Every stage runs sharded (pipeline/shard.h): --shard-index/--num-shards/--reduce, or a Slurm
  // array's environment.
  lastcot::AddShardFlags(&app, &shard_flags);
#if defined(LASTCOT_STAGE_ingest)
  app.add_option("--input,-i", input, "input dataset path (default: the recipe's input.path)");
#endif
  CLI11_PARSE(app, argc, argv);
  lastcot::SetLogQuiet(common.quiet);
  {
    lastcot::Result<lastcot::ShardSpec> shard = lastcot::ResolveShardSpec(shard_flags, lastcot::ProcessEnv);
    if (!shard.ok()) {
      lastcot::LogError(shard.status().ToString());
      return lastcot::kExitFatal;
    }
    common.shard = *shard;
  }
  lastcot::Result<lastcot::Json> recipe = lastcot::LoadRecipe(common);
  if (!recipe.ok()) {
    lastcot::LogError(recipe.status().ToString());
    return lastcot::kExitFatal;
  }
#if defined(LASTCOT_STAGE_ingest)
  if (!common.recipe.empty() || !common.overrides.empty()) {
    lastcot::Status s = lastcot::SaveRecipe(common.workspace, *recipe);
    if (!s.ok()) {
      lastcot::LogError(s.ToString());
      return lastcot::kExitFatal;
    }
  }
  return lastcot::ExitCodeFor(lastcot::RunIngest(common, *recipe, input));
#elif defined(LASTCOT_STAGE_keyframes)
  return lastcot::ExitCodeFor(lastcot::RunKeyframes(common, *recipe));
#elif defined(LASTCOT_STAGE_tokenize)
  return lastcot::ExitCodeFor(lastcot::RunTokenize(common, *recipe));
#elif defined(LASTCOT_STAGE_assemble)
  return lastcot::ExitCodeFor(lastcot::RunAssemble(common, *recipe));
#elif defined(LASTCOT_STAGE_calibrate)
  return lastcot::ExitCodeFor(lastcot::RunCalibrate(common, *recipe));
#elif defined(LASTCOT_STAGE_geometry) && !defined(LASTCOT_GEOMETRY_TORCH)
  // The model source runs in lastcot-geometry-torch (libtorch), when there is work; the import
  // source, the up-to-date check and the reduce run here.
  if (lastcot::GeometryRunsModel(*recipe) && !common.shard.reduce) {
    if (!common.force) {
      lastcot::Result<std::optional<lastcot::StageOutcome>> done =
          lastcot::GeometryUpToDate(common, *recipe);
      if (!done.ok()) return lastcot::ExitCodeFor(done.status());
      if (*done) return lastcot::ExitCodeFor(**done);
    }
    return ExecTorchTwin(argv, " (geometry.source: model needs a build with libtorch)");
  }
  return lastcot::ExitCodeFor(lastcot::RunGeometry(common, *recipe));
#elif defined(LASTCOT_STAGE_geometry)
  return lastcot::ExitCodeFor(lastcot::RunGeometry(common, *recipe));
#elif defined(LASTCOT_STAGE_pointcloud)
  return lastcot::ExitCodeFor(lastcot::RunPointcloud(common, *recipe));
#elif defined(LASTCOT_STAGE_encode) && defined(LASTCOT_ENCODE_TORCH)
  return lastcot::ExitCodeFor(lastcot::RunEncode(common, *recipe));
#elif defined(LASTCOT_STAGE_encode)
  if (!common.force) {
    lastcot::Result<std::optional<lastcot::StageOutcome>> done =
        lastcot::EncodeUpToDate(common, *recipe);
    if (!done.ok()) return lastcot::ExitCodeFor(done.status());
    if (*done) return lastcot::ExitCodeFor(**done);
  }
  // There is work: the same command line, in the executable that links libtorch.
  return ExecTorchTwin(argv, "");
#elif defined(LASTCOT_STAGE_validate)
  return lastcot::ExitCodeFor(lastcot::RunValidate(common, *recipe));
#endif
}
