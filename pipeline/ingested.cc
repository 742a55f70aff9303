#include "pipeline/ingested.h"

#include "pipeline/stage.h"

namespace lastcot {

Result<IngestedEpisodes> IngestedEpisodes::Open(const std::string& workspace, bool lowdim) {
  IngestedEpisodes e;
  Result<Json> m = LoadStageManifest(workspace, "ingest");
  if (!m.ok()) {
    return NotFound("no ingest output in " + workspace + " (run lastcot-ingest first): " +
                    m.status().message());
  }
  e.manifest_ = std::move(*m);
  e.dir_ = StageDir(workspace, "ingest");
  for (const Json& s : e.manifest_["shards"][lowdim ? "lowdim" : "episodes"]) {
    e.files_.push_back(s.at("file").get<std::string>());
    e.counts_.push_back(s.at("records").get<int64_t>());
    e.num_episodes_ += e.counts_.back();
  }
  e.reader_ = std::make_shared<ShardedRecordReader>(e.dir_, e.files_);
  return e;
}

Status IngestedEpisodes::Restrict(int64_t first, int64_t last) {
  if (first < 0 || last < first || last > num_episodes_ || next_ != 0) {
    return InvalidArgument("episode range [" + std::to_string(first) + ", " +
                           std::to_string(last) + ") of " + std::to_string(num_episodes_));
  }
  size_t file = 0;
  int64_t skip = first;
  while (file < files_.size() && skip >= counts_[file]) skip -= counts_[file++];
  reader_ = std::make_shared<ShardedRecordReader>(
      dir_, std::vector<std::string>(files_.begin() + file, files_.end()));
  next_ = first - skip;
  std::string scratch;
  while (skip-- > 0) {
    LASTCOT_ASSIGN_OR_RETURN(bool more, NextRecord(&scratch));
    if (!more) return DataLoss(where() + ": fewer records than the ingest manifest lists");
  }
  end_ = last;
  return Status::Ok();
}

Result<bool> IngestedEpisodes::NextRecord(std::string* record) {
  if (end_ >= 0 && next_ >= end_) return false;
  LASTCOT_ASSIGN_OR_RETURN(bool more, reader_->Next(record));
  if (more) ++next_;
  return more;
}

std::string IngestedEpisodes::where() const {
  int64_t i = next_ - 1;
  for (size_t s = 0; s < files_.size(); ++s) {
    if (i < counts_[s]) return dir_ + "/" + files_[s] + " record " + std::to_string(i);
    i -= counts_[s];
  }
  return dir_;
}

}  // namespace lastcot
