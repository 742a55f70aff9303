// Logging: a thin wrapper so that spdlog stays out of public headers. All logs go to stderr;
// stdout is kept for machine-readable output.
#pragma once

#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace lastcot {

void LogInfo(const std::string& msg);
void LogWarn(const std::string& msg);
void LogError(const std::string& msg);
void SetLogQuiet(bool quiet);  // only warnings and errors

// Progress of a long stage on stderr, at most ~2 lines per second:
//   "ingest: 1200/5000 episodes (24.0%) 310.5 episodes/s ETA 12s"
// and a closing summary line from Finish(). Thread-safe.
class Progress {
 public:
  Progress(std::string stage, std::string unit, int64_t total);
  void Add(int64_t n = 1);
  void SetTotal(int64_t total);
  // Prints "<stage>: done: <summary> in <secs>s (<rate> <unit>/s), peak RSS <MiB> MiB".
  void Finish(const std::string& summary);
  double elapsed_s() const;

 private:
  void Print(bool force);
  std::string stage_, unit_;
  int64_t total_ = 0, done_ = 0;
  std::chrono::steady_clock::time_point start_, last_print_;
  std::mutex mu_;
};

}  // namespace lastcot
