#include "tools/stage_process.h"

#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>

extern char** environ;

namespace lastcot {
namespace {
// The child's end of the outcome pipe (pipeline/stage.h, kOutcomeFdEnv).
constexpr int kOutcomeFd = 3;
}  // namespace

Result<Spawned> Spawn(const std::vector<std::string>& argv, SpawnCapture capture) {
  int fds[2];
  if (::pipe(fds) != 0) return IoError(std::string("pipe: ") + std::strerror(errno));
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  const int target = capture == SpawnCapture::kStdout ? STDOUT_FILENO : kOutcomeFd;
  // In order: the read end goes first (it may be fd 3 itself), then the write end moves to its
  // place unless it is there already.
  posix_spawn_file_actions_addclose(&fa, fds[0]);
  if (fds[1] != target) {
    posix_spawn_file_actions_adddup2(&fa, fds[1], target);
    posix_spawn_file_actions_addclose(&fa, fds[1]);
  }
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  std::vector<std::string> env_strings;
  std::vector<char*> env;
  for (char** e = environ; *e != nullptr; ++e) {
    if (std::strncmp(*e, kOutcomeFdEnv, std::strlen(kOutcomeFdEnv)) == 0 &&
        (*e)[std::strlen(kOutcomeFdEnv)] == '=') {
      continue;  // ours, from a lastcot-run above us: the child reports to us only
    }
    env.push_back(*e);
  }
  if (capture == SpawnCapture::kOutcome) {
    env_strings.push_back(std::string(kOutcomeFdEnv) + "=" + std::to_string(kOutcomeFd));
    env.push_back(env_strings.back().data());
  }
  env.push_back(nullptr);
  pid_t pid = 0;
  const int rc = posix_spawnp(&pid, args[0], &fa, nullptr, args.data(), env.data());
  posix_spawn_file_actions_destroy(&fa);
  ::close(fds[1]);
  if (rc != 0) {
    ::close(fds[0]);
    return NotFound("cannot run " + argv[0] + ": " + std::strerror(rc));
  }
  Spawned s;
  char buf[4096];
  for (;;) {
    const ssize_t n = ::read(fds[0], buf, sizeof(buf));
    if (n > 0) {
      s.out.append(buf, static_cast<size_t>(n));
    } else if (n == 0 || errno != EINTR) {
      break;
    }
  }
  ::close(fds[0]);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (WIFEXITED(status)) {
    s.exit_code = WEXITSTATUS(status);
  } else if (WIFSIGNALED(status)) {
    s.signal = WTERMSIG(status);
  }
  return s;
}

Result<std::string> ToolsDir() {
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return IoError("cannot read /proc/self/exe: " + ec.message());
  return self.parent_path().string();
}

std::vector<std::string> StageArgs(const CommonOptions& common, const std::string& input,
                                   const std::string& stage) {
  std::vector<std::string> args;
  if (stage == "ingest") {
    if (!common.recipe.empty()) args.insert(args.end(), {"--recipe", common.recipe});
    for (const std::string& o : common.overrides) args.insert(args.end(), {"--set", o});
    if (!input.empty()) args.insert(args.end(), {"--input", input});
  }
  return args;
}

std::vector<std::string> CommonStageArgs(const CommonOptions& common) {
  std::vector<std::string> args;
  if (common.threads != 0) args.insert(args.end(), {"--threads", std::to_string(common.threads)});
  if (common.force) args.push_back("--force");
  if (common.quiet) args.push_back("--quiet");
  return args;
}

}  // namespace lastcot
