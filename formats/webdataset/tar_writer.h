// Deterministic WebDataset tar shards, written with libarchive.
//
// A shard is a POSIX tar (libarchive "pax restricted": plain ustar headers, with a pax extended
// header only for entries ustar cannot describe, e.g. names over 100 bytes that cannot be split).
// Output is a pure function of the entries added: regular files, mode 0644, uid/gid 0, empty
// uname/gname, a fixed mtime (0 by default), entries in the order added, padded to 10240-byte
// records like GNU tar and Python's tarfile.
//
// Crash safety: bytes go to "<final>.tmp" in the same directory; Finish() closes, fsyncs and
// renames it to <final>. A writer destroyed without a successful Finish() deletes the temp file,
// so a reader never sees a partial shard under the final name.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto shard, TarShardWriter::Create(dir + "/train-000000.tar"));
//   WebDatasetSampleWriter samples(shard.get());
//   LASTCOT_RETURN_IF_ERROR(samples.AddSample("ep000017_0003",
//                                             {{"jpg", jpeg_bytes}, {"actions.npy", npy}}));
//   LASTCOT_ASSIGN_OR_RETURN(ShardInfo info, shard->Finish());  // info.sha256 for the manifest
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_set>
#include <utility>
#include <vector>

#include "pipeline/status.h"

namespace lastcot {

struct ShardInfo {
  std::string path;          // the final path
  uint64_t num_bytes = 0;    // size of the tar file
  std::string sha256;        // lowercase hex digest of the tar file's bytes
  uint64_t num_entries = 0;  // files in the tar
};

// A tar member name is valid when it is non-empty, relative (no leading '/'), has no empty, "."
// or ".." components (so no "a//b" and no trailing '/'), and is printable ASCII without
// backslashes (non-ASCII names would go through libarchive's locale-dependent charset
// conversion). Returns kInvalidArgument naming the problem otherwise.
Status ValidateTarEntryName(std::string_view name);

class TarShardWriter {
 public:
  struct Options {
    int64_t mtime = 0;  // seconds since the epoch stamped on every entry
  };

  // Opens "<final_path>.tmp" for writing (truncating a stale one). kIoError if it cannot be created.
  static Result<std::unique_ptr<TarShardWriter>> Create(const std::string& final_path);
  static Result<std::unique_ptr<TarShardWriter>> Create(const std::string& final_path,
                                                        const Options& options);

  ~TarShardWriter();  // without a successful Finish(): discards the temp file
  TarShardWriter(const TarShardWriter&) = delete;
  TarShardWriter& operator=(const TarShardWriter&) = delete;

  // Appends one regular file. kInvalidArgument (and nothing written) for an invalid or duplicate
  // name; kIoError / kInternal if writing fails, after which the writer stays failed and every
  // later call returns that error.
  Status AddFile(std::string_view name, std::string_view bytes);

  // Writes the end-of-archive marker, fsyncs, renames the temp file to the final path and returns
  // its size and sha256. May be called once; AddFile() is refused afterwards.
  Result<ShardInfo> Finish();

  // Whether an entry of this name was already added.
  bool HasEntry(std::string_view name) const { return names_.count(std::string(name)) != 0; }

  const std::string& final_path() const { return final_path_; }
  const std::string& temp_path() const { return temp_path_; }
  uint64_t num_entries() const { return num_entries_; }
  // Size the tar will have if finished now (headers + padded data + end marker + record padding);
  // for rolling over to a new shard at a size target.
  uint64_t estimated_size() const;

 private:
  struct State;
  TarShardWriter(std::string final_path, const Options& options);
  Status Fail(Status status);  // records a fatal error and returns it
  void Discard();              // drops the archive and removes the temp file

  std::string final_path_;
  std::string temp_path_;
  Options options_;
  std::unique_ptr<State> state_;
  std::unordered_set<std::string> names_;
  uint64_t num_entries_ = 0;
  uint64_t entry_bytes_ = 0;  // sum of 512-byte headers and padded data so far
  bool finished_ = false;
  Status failed_;  // non-OK once a write failed
};

// WebDataset conventions on top of a TarShardWriter: a sample is a key plus files "key.ext",
// written contiguously. The key may contain '/' (directories) but no '.', since WebDataset splits
// the basename at its first '.'; an extension is non-empty and may itself be dotted
// ("seg.png"), but has no '/' and no empty dot-separated part.
Status ValidateSampleKey(std::string_view key);
Status ValidateSampleExtension(std::string_view ext);

class WebDatasetSampleWriter {
 public:
  explicit WebDatasetSampleWriter(TarShardWriter* shard) : shard_(shard) {}

  // Writes "key.ext" for each (ext, bytes) in order. Everything is validated before anything is
  // written: kInvalidArgument for a bad key/extension, no files, a repeated extension within the
  // sample, or a key already used in this shard (that would split one sample into two).
  Status AddSample(std::string_view key,
                   const std::vector<std::pair<std::string, std::string>>& files);

  uint64_t num_samples() const { return num_samples_; }
  TarShardWriter* shard() const { return shard_; }

 private:
  TarShardWriter* shard_;
  std::unordered_set<std::string> keys_;
  uint64_t num_samples_ = 0;
};

}  // namespace lastcot
