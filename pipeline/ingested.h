// Reading the ingest stage's output from later stages: the episodes in manifest order.
//
//   LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes eps, IngestedEpisodes::Open(ws, /*lowdim=*/true));
//   std::string record;
//   while (true) {
//     LASTCOT_ASSIGN_OR_RETURN(bool more, eps.NextRecord(&record));
//     if (!more) break;
//     LASTCOT_ASSIGN_OR_RETURN(Episode ep, ParseEpisode(record, eps.where()));
//   }
#pragma once

#include <memory>
#include <string>

#include "pipeline/json_util.h"
#include "pipeline/record_store.h"
#include "pipeline/status.h"

namespace lastcot {

class IngestedEpisodes {
 public:
  // lowdim: read the light copy without colour and depth bytes.
  static Result<IngestedEpisodes> Open(const std::string& workspace, bool lowdim);
  Result<bool> NextRecord(std::string* record);
  // Reads only episodes [first, last) of the manifest order (a shard's range; call before the
  // first NextRecord): files wholly before `first` are not opened.
  Status Restrict(int64_t first, int64_t last);
  int64_t num_episodes() const { return num_episodes_; }
  // "DIR/ingest/episodes-00000.tfrecord record 3" of the last record, for error messages.
  std::string where() const;
  const Json& manifest() const { return manifest_; }

 private:
  Json manifest_;
  std::string dir_;
  std::vector<std::string> files_;
  std::vector<int64_t> counts_;
  std::shared_ptr<ShardedRecordReader> reader_;
  int64_t num_episodes_ = 0, next_ = 0, end_ = -1;  // end_ < 0: read to the end
};

}  // namespace lastcot
