// Shared helpers for the libFuzzer targets in fuzz/ (see fuzz/CMakeLists.txt).
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

namespace lastcot::fuzz {

// A per-process scratch file for targets whose API reads from a path. Created once (mkstemp in
// $TMPDIR or /tmp), rewritten for every input, removed at exit.
class ScratchFile {
 public:
  explicit ScratchFile(const char* suffix) {
    const char* tmp = std::getenv("TMPDIR");
    std::string templ = std::string(tmp && *tmp ? tmp : "/tmp") + "/lastcot_fuzz_XXXXXX";
    templ += suffix;
    std::string buf = templ;
    const int fd = mkstemps(buf.data(), static_cast<int>(std::string(suffix).size()));
    if (fd < 0) {
      std::perror("lastcot fuzz: mkstemps");
      std::abort();
    }
    close(fd);
    path_ = buf;
  }
  ~ScratchFile() { std::remove(path_.c_str()); }
  const std::string& path() const { return path_; }

  // Replaces the file's contents with data[0, size).
  void Write(const uint8_t* data, size_t size) const {
    std::FILE* f = std::fopen(path_.c_str(), "wb");
    if (f == nullptr) {
      std::perror("lastcot fuzz: fopen");
      std::abort();
    }
    if (size > 0 && std::fwrite(data, 1, size, f) != size) {
      std::perror("lastcot fuzz: fwrite");
      std::abort();
    }
    std::fclose(f);
  }

 private:
  std::string path_;
};

}  // namespace lastcot::fuzz
