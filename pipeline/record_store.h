// Sharded record files in the workspace: TFRecord framing (CRC-checked), one serialised
// protobuf per record, shards named "<prefix>-NNNNN.tfrecord" and filled in order. A new shard
// starts when the current one reaches max_records or max_bytes, so the assignment of records to
// shards depends only on the records, never on timing or threads; no shard is ever empty.
//
//   ShardedRecordWriter w(dir, "episodes", {.max_records = 256, .max_bytes = 1 << 30});
//   LASTCOT_RETURN_IF_ERROR(w.Add(serialized));     // returns (shard, index) via out params
//   LASTCOT_ASSIGN_OR_RETURN(auto shards, w.Finish());
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "pipeline/files.h"
#include "pipeline/status.h"
#include "pipeline/tfrecord.h"

namespace lastcot {

struct ShardLimits {
  int64_t max_records = 256;          // records per shard
  int64_t max_bytes = int64_t{1} << 30;  // bytes per shard (a record is never split)
};

struct ShardFile {
  std::string file;  // file name relative to the stage directory
  int64_t num_records = 0;
  FileInfo info;
};

class ShardedRecordWriter {
 public:
  ShardedRecordWriter(std::string dir, std::string prefix, ShardLimits limits);
  // Appends a record; *shard and *index (optional) receive where it went.
  Status Add(std::string_view record, int64_t* shard = nullptr, int64_t* index = nullptr);
  Result<std::vector<ShardFile>> Finish();
  static std::string ShardName(const std::string& prefix, int64_t shard);
  // Records from here on belong to work unit `unit` (units only increase): the current file is
  // closed and the unit's files are named "<prefix>-UUUUU-KKK.tfrecord" (KKK from 0 within the
  // unit), so a unit's files depend on nothing outside it. Sharded ingest relies on this: a shard
  // of whole units writes exactly the files a single run writes for them.
  Status StartUnit(int64_t unit);

 private:
  Status CloseCurrent();
  std::string dir_, prefix_;
  ShardLimits limits_;
  std::unique_ptr<AtomicFile> current_;
  int64_t current_records_ = 0, current_bytes_ = 0;
  int64_t unit_ = -1, unit_files_ = 0;  // unit_ < 0: no units, files named by their position
  std::vector<ShardFile> done_;
  std::string CurrentName() const;
};

// Reads the records of a list of shard files in order.
class ShardedRecordReader {
 public:
  ShardedRecordReader(std::string dir, std::vector<std::string> files)
      : dir_(std::move(dir)), files_(std::move(files)) {}
  // False at the end of the last shard. Errors name the shard and record.
  Result<bool> Next(std::string* record);
  // Passes over the next n records without reading them (seeking; a shard's starting point).
  // InvalidData when the shards hold fewer.
  Status Skip(int64_t n);

 private:
  std::string dir_;
  std::vector<std::string> files_;
  size_t next_file_ = 0;
  std::unique_ptr<TfRecordReader> reader_;
};

}  // namespace lastcot
