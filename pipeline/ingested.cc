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

Result<bool> IngestedEpisodes::NextRecord(std::string* record) {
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
