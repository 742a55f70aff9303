// lastcot-run's stages as child processes: where the stage executables are, the arguments each
// gets, and running one without a shell.
//
// lastcot-run runs every stage as its own executable (lastcot-<stage>, beside lastcot-run), here
// (local mode) or as a Slurm job (tools/run_slurm.h), with the same arguments. So lastcot-run
// itself links only the pipeline core: `lastcot-run --help` maps no libtorch, PCL or image
// codecs, and libtorch is loaded only by a recipe that has an encode stage, in lastcot-encode.
//
//   LASTCOT_ASSIGN_OR_RETURN(std::string tools, ToolsDir());
//   std::vector<std::string> argv = {tools + "/lastcot-keyframes", "--workspace", ws};
//   Append(&argv, StageArgs(common, input, "keyframes"));
//   Append(&argv, CommonStageArgs(common));
//   LASTCOT_ASSIGN_OR_RETURN(Spawned child, Spawn(argv, SpawnCapture::kOutcome));
#pragma once

#include <string>
#include <vector>

#include "pipeline/stage.h"

namespace lastcot {

enum class SpawnCapture {
  kStdout,   // the child's stdout is returned in Spawned::out (sbatch --parsable's job id)
  kOutcome,  // stdout and stderr stay ours; the child's StageOutcome line (LASTCOT_OUTCOME_FD,
             // pipeline/stage.h) is returned in Spawned::out
};

struct Spawned {
  int exit_code = -1;   // the child's exit status; -1 when it was killed by a signal
  int signal = 0;       // the signal that killed it, else 0
  std::string out;      // what SpawnCapture chose
};

// Runs argv[0] (looked up on PATH when it has no '/') with argv and our environment; no shell.
// Waits for it. An error only when it could not be started.
Result<Spawned> Spawn(const std::vector<std::string>& argv, SpawnCapture capture);

// The folder of the running executable: the stage executables sit beside lastcot-run (the
// build's tools/ or an install's bin/).
Result<std::string> ToolsDir();

// What a stage's command line carries after `--workspace DIR`, in local and in Slurm mode: the
// recipe is DIR/recipe.json, saved by lastcot-run with the --set overrides applied; ingest also
// gets --recipe, --set and --input as lastcot-run was given them (it saves the recipe too when
// run alone, and it needs the input).
std::vector<std::string> StageArgs(const CommonOptions& common, const std::string& input,
                                   const std::string& stage);
// --threads, --force and --quiet as lastcot-run was given them.
std::vector<std::string> CommonStageArgs(const CommonOptions& common);

}  // namespace lastcot
