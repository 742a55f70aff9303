#include "pipeline/record_store.h"

#include <cstdio>

namespace lastcot {

ShardedRecordWriter::ShardedRecordWriter(std::string dir, std::string prefix, ShardLimits limits)
    : dir_(std::move(dir)), prefix_(std::move(prefix)), limits_(limits) {}

std::string ShardedRecordWriter::ShardName(const std::string& prefix, int64_t shard) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "-%05lld.tfrecord", static_cast<long long>(shard));
  return prefix + buf;
}

std::string ShardedRecordWriter::CurrentName() const {
  if (unit_ < 0) return ShardName(prefix_, static_cast<int64_t>(done_.size()));
  char buf[48];
  std::snprintf(buf, sizeof(buf), "-%05lld-%03lld.tfrecord", static_cast<long long>(unit_),
                static_cast<long long>(unit_files_));
  return prefix_ + buf;
}

Status ShardedRecordWriter::StartUnit(int64_t unit) {
  if (unit == unit_) return Status::Ok();
  if (unit < unit_) return Internal("record units must increase");
  LASTCOT_RETURN_IF_ERROR(CloseCurrent());
  unit_ = unit;
  unit_files_ = 0;
  return Status::Ok();
}

Status ShardedRecordWriter::Add(std::string_view record, int64_t* shard, int64_t* index) {
  const int64_t framed = static_cast<int64_t>(record.size()) + 16;
  if (current_ && (current_records_ >= limits_.max_records ||
                   (current_records_ > 0 && current_bytes_ + framed > limits_.max_bytes))) {
    LASTCOT_RETURN_IF_ERROR(CloseCurrent());
  }
  if (!current_) {
    LASTCOT_ASSIGN_OR_RETURN(
        current_, AtomicFile::Create(dir_ + "/" + CurrentName()));
  }
  // Framed here so that AtomicFile hashes exactly the bytes written.
  LASTCOT_RETURN_IF_ERROR(current_->Write(FrameTfRecord(record)));
  if (shard) *shard = static_cast<int64_t>(done_.size());
  if (index) *index = current_records_;
  ++current_records_;
  current_bytes_ += framed;
  return Status::Ok();
}

Status ShardedRecordWriter::CloseCurrent() {
  if (!current_) return Status::Ok();
  LASTCOT_ASSIGN_OR_RETURN(FileInfo info, current_->Commit());
  ShardFile f;
  f.file = CurrentName();
  ++unit_files_;
  f.num_records = current_records_;
  f.info = info;
  done_.push_back(f);
  current_.reset();
  current_records_ = 0;
  current_bytes_ = 0;
  return Status::Ok();
}

Result<std::vector<ShardFile>> ShardedRecordWriter::Finish() {
  LASTCOT_RETURN_IF_ERROR(CloseCurrent());
  std::vector<std::string> keep;
  for (const auto& f : done_) keep.push_back(f.file);
  // Shards beyond the new count, left by an earlier run with more data, are stale.
  LASTCOT_RETURN_IF_ERROR(RemoveFilesNotIn(dir_, prefix_ + "-", keep));
  return done_;
}

Result<bool> ShardedRecordReader::Next(std::string* record) {
  while (true) {
    if (!reader_) {
      if (next_file_ >= files_.size()) return false;
      LASTCOT_ASSIGN_OR_RETURN(reader_, TfRecordReader::Open(dir_ + "/" + files_[next_file_]));
      ++next_file_;
    }
    LASTCOT_ASSIGN_OR_RETURN(bool more, reader_->Next(record));
    if (more) return true;
    reader_.reset();
  }
}

Status ShardedRecordReader::Skip(int64_t n) {
  while (n > 0) {
    if (!reader_) {
      if (next_file_ >= files_.size()) {
        return InvalidData("records in " + dir_ + ": " + std::to_string(n) +
                           " fewer than the ingest output has episodes");
      }
      LASTCOT_ASSIGN_OR_RETURN(reader_, TfRecordReader::Open(dir_ + "/" + files_[next_file_]));
      ++next_file_;
    }
    LASTCOT_ASSIGN_OR_RETURN(bool more, reader_->Skip());
    if (more) {
      --n;
    } else {
      reader_.reset();
    }
  }
  return Status::Ok();
}

}  // namespace lastcot
