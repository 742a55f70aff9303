// lastcot-run --slurm: the recipe's stages as a chain of Slurm jobs (tools/slurm/README.md).
//
// One job per stage in lastcot-run's order, each `--dependency=afterok:` on the one before (with
// --kill-on-invalid-dep=yes, so a failed stage cancels the rest of the chain). With
// --num-shards N > 1 every stage (pipeline/shard.h) becomes a job array
// `--array=0-(N-1)` plus a reduce job afterok on the whole array. Every job runs
// tools/slurm/stage.sbatch (copied to <build>/tools/slurm/ beside lastcot-run), which runs
// <dir of lastcot-run>/lastcot-<stage>. sbatch is started with posix_spawnp, never through a shell.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "pipeline/stage.h"

namespace lastcot {

struct SlurmOptions {
  bool enabled = false;     // --slurm
  int64_t num_shards = 1;   // --num-shards N >= 1: array tasks for every stage (1: no arrays)
  std::string sbatch_args;  // --sbatch-args "...": extra options for every sbatch call
  std::string script;       // --sbatch-script FILE; default <dir of lastcot-run>/slurm/stage.sbatch
  bool wait = false;        // --wait: block until the last job ends, exit with the chain's outcome
};

// Submits `stages` (as PlanStages decided them; the recipe is already saved in the workspace).
// Returns the exit status of lastcot-run: without --wait 0 once everything is submitted (2 when a
// submission failed; the jobs already submitted are cancelled); with --wait the local mode's
// status for the whole chain (0, 1 some episodes failed, 2, 3 the validation gate failed).
int RunOnSlurm(const CommonOptions& common, const std::string& input,
               const std::vector<std::string>& stages, const SlurmOptions& opts);

// "--partition=cpu --comment='a b'" -> {"--partition=cpu", "--comment=a b"}: split on blanks,
// single and double quotes group, backslash escapes; nothing is expanded. Error on an open quote.
Result<std::vector<std::string>> SplitArgs(const std::string& text);

}  // namespace lastcot
