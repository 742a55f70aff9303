#include "pipeline/log.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <sys/resource.h>

#include <cstdio>

namespace lastcot {
namespace {

spdlog::logger& Logger() {
  static std::shared_ptr<spdlog::logger> logger = [] {
    auto l = spdlog::stderr_color_mt("lastcot");
    l->set_pattern("[%H:%M:%S] %^%l%$ %v");
    return l;
  }();
  return *logger;
}

std::string FormatSeconds(double s) {
  char buf[32];
  if (s < 120) {
    std::snprintf(buf, sizeof(buf), "%.0fs", s);
  } else if (s < 7200) {
    std::snprintf(buf, sizeof(buf), "%.0fm%02.0fs", s / 60, static_cast<double>(static_cast<int64_t>(s) % 60));
  } else {
    std::snprintf(buf, sizeof(buf), "%.1fh", s / 3600);
  }
  return buf;
}

}  // namespace

void LogInfo(const std::string& msg) { Logger().info(msg); }
void LogWarn(const std::string& msg) { Logger().warn(msg); }
void LogError(const std::string& msg) { Logger().error(msg); }
void SetLogQuiet(bool quiet) {
  Logger().set_level(quiet ? spdlog::level::warn : spdlog::level::info);
}

Progress::Progress(std::string stage, std::string unit, int64_t total)
    : stage_(std::move(stage)), unit_(std::move(unit)), total_(total),
      start_(std::chrono::steady_clock::now()), last_print_(start_) {}

void Progress::SetTotal(int64_t total) {
  std::lock_guard<std::mutex> lock(mu_);
  total_ = total;
}

void Progress::Add(int64_t n) {
  std::lock_guard<std::mutex> lock(mu_);
  done_ += n;
  Print(false);
}

double Progress::elapsed_s() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void Progress::Print(bool force) {
  const auto now = std::chrono::steady_clock::now();
  if (!force && now - last_print_ < std::chrono::milliseconds(500)) return;
  last_print_ = now;
  const double secs = std::chrono::duration<double>(now - start_).count();
  const double rate = secs > 0 ? done_ / secs : 0.0;
  char line[256];
  if (total_ > 0) {
    const double eta = rate > 0 ? (total_ - done_) / rate : 0.0;
    std::snprintf(line, sizeof(line), "%s: %lld/%lld %s (%.1f%%) %.1f %s/s ETA %s",
                  stage_.c_str(), static_cast<long long>(done_), static_cast<long long>(total_),
                  unit_.c_str(), 100.0 * done_ / total_, rate, unit_.c_str(),
                  FormatSeconds(eta).c_str());
  } else {
    std::snprintf(line, sizeof(line), "%s: %lld %s %.1f %s/s", stage_.c_str(),
                  static_cast<long long>(done_), unit_.c_str(), rate, unit_.c_str());
  }
  Logger().info(line);
}

void Progress::Finish(const std::string& summary) {
  std::lock_guard<std::mutex> lock(mu_);
  const double secs = elapsed_s();
  char line[512];
  struct rusage usage {};
  ::getrusage(RUSAGE_SELF, &usage);  // ru_maxrss is in KiB on Linux
  std::snprintf(line, sizeof(line), "%s: done: %s in %.2fs (%.1f %s/s), peak RSS %.1f MiB",
                stage_.c_str(), summary.c_str(), secs, secs > 0 ? done_ / secs : 0.0,
                unit_.c_str(), usage.ru_maxrss / 1024.0);
  Logger().info(line);
}

}  // namespace lastcot
