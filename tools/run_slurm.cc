#include "tools/run_slurm.h"

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <thread>

#include "pipeline/files.h"
#include "pipeline/log.h"
#include "pipeline/shard.h"
#include "tools/stage_process.h"

namespace lastcot {
namespace {
namespace fs = std::filesystem;

std::string Joined(const std::vector<std::string>& v) {
  std::string s;
  for (const std::string& a : v) s += (s.empty() ? "" : " ") + a;
  return s;
}

// One submitted job of the chain.
struct Job {
  std::string name;   // "keyframes", "keyframes-reduce"
  std::string id;     // Slurm job id (of the array for an array)
  std::string log;    // its log file pattern
  bool array = false;
};

Result<std::string> Submit(const std::vector<std::string>& argv) {
  Result<Spawned> spawned = Spawn(argv, SpawnCapture::kStdout);
  if (!spawned.ok()) return NotFound(spawned.status().message() + " (is Slurm installed and on PATH?)");
  const Spawned& s = *spawned;
  // --parsable: "jobid" or "jobid;cluster".
  std::string id = s.out.substr(0, s.out.find_first_of(";\n"));
  const bool numeric = !id.empty() && std::all_of(id.begin(), id.end(), ::isdigit);
  if (s.exit_code != 0 || !numeric) {
    return Internal("sbatch failed (exit " + std::to_string(s.exit_code) + ", output '" + s.out +
                    "'): " + Joined(argv));
  }
  return id;
}

void Cancel(const std::vector<Job>& jobs) {
  if (jobs.empty()) return;
  std::vector<std::string> argv = {"scancel"};
  for (const Job& j : jobs) argv.push_back(j.id);
  (void)Spawn(argv, SpawnCapture::kStdout);
}

// A job's state from `scontrol show job -o ID` (one line per array task; no accounting needed).
struct JobState {
  bool known = false;          // scontrol knew the job (it forgets MinJobAge after the end)
  bool ended = false;          // every task in a final state
  bool completed = false;      // every task COMPLETED
  bool never_runs = false;     // pending on a dependency that can no longer be satisfied
  int exit_code = 0;           // the first non-zero task exit code
  std::string state;           // e.g. "FAILED (task 2)"
};

std::string Field(const std::string& line, const std::string& key) {
  size_t p = 0;
  while ((p = line.find(key + "=", p)) != std::string::npos) {
    if (p == 0 || line[p - 1] == ' ') {
      p += key.size() + 1;
      return line.substr(p, line.find(' ', p) - p);
    }
    ++p;
  }
  return "";
}

JobState Query(const std::string& id) {
  JobState js;
  Result<Spawned> s = Spawn({"scontrol", "show", "job", "-o", id}, SpawnCapture::kStdout);
  if (!s.ok() || s->exit_code != 0) return js;
  js.ended = js.completed = true;
  size_t start = 0;
  while (start < s->out.size()) {
    const size_t end = s->out.find('\n', start);
    const std::string line = s->out.substr(start, end == std::string::npos ? end : end - start);
    start = end == std::string::npos ? s->out.size() : end + 1;
    const std::string state = Field(line, "JobState");
    if (state.empty()) continue;
    js.known = true;
    static const char* kFinal[] = {"COMPLETED", "FAILED",    "CANCELLED", "TIMEOUT",
                                   "NODE_FAIL", "PREEMPTED", "BOOT_FAIL", "DEADLINE",
                                   "OUT_OF_MEMORY"};
    const bool final = std::any_of(std::begin(kFinal), std::end(kFinal),
                                   [&](const char* f) { return state == f; });
    if (state == "PENDING" && Field(line, "Reason") == "DependencyNeverSatisfied") js.never_runs = true;
    if (!final) js.ended = false;
    if (state != "COMPLETED") {
      js.completed = false;
      if (js.state.empty() && final) {
        const std::string task = Field(line, "ArrayTaskId");
        js.state = state + (task.empty() ? "" : " (array task " + task + ")");
        const std::string ec = Field(line, "ExitCode");  // "3:0": exit code, signal
        js.exit_code = std::atoi(ec.c_str());
      }
    }
  }
  if (!js.known) js.ended = js.completed = false;
  return js;
}

// --wait: polls the last job until it ends; then the chain's outcome as lastcot-run's exit code.
int Wait(const CommonOptions& common, const std::vector<std::string>& stages,
         const std::vector<Job>& jobs) {
  const Job& last = jobs.back();
  LogInfo("lastcot-run: waiting for job " + last.id + " (" + last.name + ")");
  JobState ls;
  for (;;) {
    ls = Query(last.id);
    if (!ls.known) {
      LogError("lastcot-run: Slurm does not know job " + last.id + " (any more); see " + last.log);
      return kExitFatal;
    }
    if (ls.ended || ls.never_runs) break;
    std::this_thread::sleep_for(std::chrono::seconds(2));
  }
  if (!ls.completed) {
    // The first job of the chain that did not complete is the cause; the rest were cancelled.
    for (const Job& j : jobs) {
      const JobState js = Query(j.id);
      if (!js.known || js.completed) continue;
      if (!js.ended) continue;
      LogError("lastcot-run: job " + j.id + " (" + j.name + ") ended " + js.state + " with exit " +
               std::to_string(js.exit_code) + "; the later stages did not run (log: " + j.log + ")");
      Cancel(jobs);  // whatever still waits on it
      if (js.exit_code == kExitGateFailed) {
        LogError("lastcot-run: the validation gate failed (DIR/validate/report.html)");
        return kExitGateFailed;
      }
      return js.exit_code == kExitEpisodesFailed ? kExitEpisodesFailed : kExitFatal;
    }
    LogError("lastcot-run: job " + last.id + " (" + last.name + ") did not complete: " +
             (ls.never_runs ? std::string("its dependency can never be satisfied") : ls.state));
    Cancel(jobs);
    return kExitFatal;
  }
  // Episodes that failed do not stop the chain (stage.sbatch): they are in the manifests.
  int64_t failed = 0;
  for (const std::string& s : stages) {
    Result<Json> m = LoadStageManifest(common.workspace, s);
    if (m.ok()) failed = std::max(failed, m->value("/counts/failed"_json_pointer, int64_t{0}));
  }
  LogInfo("lastcot-run: the Slurm chain completed (" + std::to_string(jobs.size()) + " job(s)); " +
          std::to_string(failed) + " episode(s) failed");
  return failed > 0 ? kExitEpisodesFailed : kExitOk;
}

}  // namespace

Result<std::vector<std::string>> SplitArgs(const std::string& text) {
  std::vector<std::string> out;
  std::string cur;
  bool have = false;
  char quote = 0;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (quote != 0) {
      if (c == quote) {
        quote = 0;
      } else if (c == '\\' && quote == '"' && i + 1 < text.size()) {
        cur += text[++i];
      } else {
        cur += c;
      }
    } else if (c == '\'' || c == '"') {
      quote = c;
      have = true;
    } else if (c == '\\' && i + 1 < text.size()) {
      cur += text[++i];
      have = true;
    } else if (c == ' ' || c == '\t' || c == '\n') {
      if (have) out.push_back(cur);
      cur.clear();
      have = false;
    } else {
      cur += c;
      have = true;
    }
  }
  if (quote != 0) return InvalidArgument("--sbatch-args: unterminated quote in '" + text + "'");
  if (have) out.push_back(cur);
  return out;
}

int RunOnSlurm(const CommonOptions& common, const std::string& input,
               const std::vector<std::string>& stages, const SlurmOptions& opts) {
  std::error_code ec;
  Result<std::string> tools_dir = ToolsDir();
  if (!tools_dir.ok()) {
    LogError("lastcot-run: " + tools_dir.status().message());
    return kExitFatal;
  }
  const fs::path tools = *tools_dir;
  const std::string script = opts.script.empty() ? (tools / "slurm" / "stage.sbatch").string()
                                                 : fs::absolute(opts.script).string();
  if (!fs::is_regular_file(script)) {
    LogError("lastcot-run: batch script " + script + " not found (--sbatch-script)");
    return kExitFatal;
  }
  for (const std::string& s : stages) {
    const fs::path exe = tools / ("lastcot-" + s);
    if (::access(exe.c_str(), X_OK) != 0) {
      LogError("lastcot-run: " + exe.string() + " is missing (build the stage executables)");
      return kExitFatal;
    }
  }
  Result<std::vector<std::string>> user = SplitArgs(opts.sbatch_args);
  if (!user.ok()) {
    LogError(user.status().message());
    return kExitFatal;
  }
  // Job logs: DIR/slurm/<stage>-<job>.out (array tasks <stage>-<array job>_<task>.out).
  const std::string logs = (fs::absolute(common.workspace) / "slurm").string();
  if (Status s = MakeDirs(logs); !s.ok()) {
    LogError(s.ToString());
    return kExitFatal;
  }
  const std::string cwd = fs::current_path(ec).string();

  // What every stage job passes besides --workspace (the recipe is DIR/recipe.json, saved with
  // the --set overrides applied; ingest gets --recipe/--set/--input as the local mode gives them).
  const std::vector<std::string> common_args = CommonStageArgs(common);

  std::vector<Job> jobs;
  const auto submit = [&](const std::string& stage, const std::string& name,
                          const std::vector<std::string>& stage_args, int64_t array) -> bool {
    Job job;
    job.name = name;
    job.array = array > 1;
    job.log = logs + "/" + name + (job.array ? "-%A_%a.out" : "-%j.out");
    std::vector<std::string> argv = {"sbatch", "--parsable", "--job-name=lastcot-" + name,
                                     "--chdir=" + cwd, "--output=" + job.log};
    if (job.array) argv.push_back("--array=0-" + std::to_string(array - 1));
    if (!jobs.empty()) {
      argv.push_back("--dependency=afterok:" + jobs.back().id);
      argv.push_back("--kill-on-invalid-dep=yes");
    }
    argv.insert(argv.end(), user->begin(), user->end());
    argv.insert(argv.end(), {script, tools.string(), stage, common.workspace});
    argv.insert(argv.end(), stage_args.begin(), stage_args.end());
    argv.insert(argv.end(), common_args.begin(), common_args.end());
    Result<std::string> id = Submit(argv);
    if (!id.ok()) {
      LogError("lastcot-run: " + id.status().message());
      if (!jobs.empty()) LogError("lastcot-run: cancelling the jobs already submitted");
      Cancel(jobs);
      return false;
    }
    job.id = *id;
    std::cout << name << " " << job.id
              << (job.array ? " array=0-" + std::to_string(array - 1) : std::string()) << "\n"
              << std::flush;
    jobs.push_back(job);
    return true;
  };

  for (const std::string& s : stages) {
    std::vector<std::string> args = StageArgs(common, input, s);
    if (opts.num_shards > 1) {
      // The array tasks take their shard from SLURM_ARRAY_TASK_ID/_MIN/_COUNT (pipeline/shard.h).
      if (!submit(s, s, args, opts.num_shards)) return kExitFatal;
      std::vector<std::string> reduce = args;
      reduce.insert(reduce.end(), {"--reduce", "--num-shards", std::to_string(opts.num_shards)});
      if (!submit(s, s + "-reduce", reduce, 1)) return kExitFatal;
    } else {
      if (!submit(s, s, args, 1)) return kExitFatal;
    }
  }
  LogInfo("lastcot-run: submitted " + std::to_string(jobs.size()) + " Slurm job(s) for " +
          std::to_string(stages.size()) + " stage(s); logs in " + logs);
  if (!opts.wait) return kExitOk;
  return Wait(common, stages, jobs);
}

}  // namespace lastcot
