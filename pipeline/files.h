// File helpers: atomic writes (temporary name + rename), hashing, reading.
//
// Every output file of lastcot goes through AtomicFile so that a crash or a failed episode never
// leaves a partial file under its final name:
//   LASTCOT_ASSIGN_OR_RETURN(auto f, AtomicFile::Create("/ws/ingest/manifest.json"));
//   LASTCOT_RETURN_IF_ERROR(f->Write(text));
//   LASTCOT_ASSIGN_OR_RETURN(FileInfo info, f->Commit());  // renames; or leaves an identical
//                                                          // existing file untouched
#pragma once

#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "pipeline/status.h"

namespace lastcot {

struct FileInfo {
  std::string path;
  uint64_t num_bytes = 0;
  std::string sha256;  // lowercase hex
  bool rewritten = false;  // false when an identical file was already there and was kept
};

// Incremental SHA-256 (OpenSSL).
class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  void Update(std::string_view data);
  std::string HexDigest();  // finishes; call once

 private:
  void* ctx_;
};

std::string Sha256Hex(std::string_view data);
Result<std::string> Sha256OfFile(const std::string& path);

// Writes to "<path>.tmp.<pid>" beside the final path; Commit() flushes, fsyncs and renames.
// If the final file already exists with identical bytes, the temporary is discarded and the
// existing file (and its mtime) is kept, so re-running a stage never rewrites unchanged outputs.
// Destroying an uncommitted AtomicFile removes the temporary.
class AtomicFile {
 public:
  static Result<std::unique_ptr<AtomicFile>> Create(const std::string& path);
  ~AtomicFile();
  Status Write(std::string_view data);
  std::FILE* stream() { return file_; }  // for writers that write directly; keep Write() for hashing
  Result<FileInfo> Commit();
  const std::string& path() const { return path_; }
  const std::string& temp_path() const { return temp_path_; }

 private:
  AtomicFile(std::string path, std::string temp, std::FILE* f)
      : path_(std::move(path)), temp_path_(std::move(temp)), file_(f) {}
  std::string path_, temp_path_;
  std::FILE* file_ = nullptr;
  Sha256 hash_;
  uint64_t bytes_ = 0;
  bool committed_ = false;
};

Status WriteFileAtomic(const std::string& path, std::string_view data, FileInfo* info = nullptr);
// Copies the file at `path` to the end of `out` in 1 MiB pieces (merging shard parts).
Status AppendFileTo(const std::string& path, AtomicFile* out);
Result<std::string> ReadFileToString(const std::string& path);
Status MakeDirs(const std::string& dir);
// Removes "*.tmp.*" files left in `dir` by a killed run (not recursive).
Status RemoveStaleTemporaries(const std::string& dir);
// Removes files in `dir` whose names start with `prefix` and are not in `keep` (old shards after
// a re-run produced fewer of them).
Status RemoveFilesNotIn(const std::string& dir, const std::string& prefix,
                        const std::vector<std::string>& keep);

}  // namespace lastcot
