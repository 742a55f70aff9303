// The reader interface: every input format is one source file in formats/<name>/ implementing
// EpisodeReader, registered by one explicit line in formats/registry/registry.cc.
//
// Ingest drives a reader as a streaming pipeline with bounded memory:
//   Open(input) -> ItemCursor::Next() (serial, cheap: frames a record or lists a folder)
//              -> Decode(item) (parallel on the thread pool, the expensive part)
//              -> the shard writer (serial, in item order, so output does not depend on threads).
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader("rlds", recipe["input"]));
//   LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open("/data/bridge/1.0.0"));
//   while (true) {
//     LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> item, cursor->Next());
//     if (!item) break;
//     Result<Episode> ep = reader->Decode(*item);   // failed -> recorded, skipped
//   }
#pragma once

#include <algorithm>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/episode.h"
#include "pipeline/status.h"

namespace lastcot {

// One unit of work: one episode's worth of undecoded input.
struct RawItem {
  int64_t ordinal = 0;       // position in the cursor's deterministic order, from 0
  std::string source_file;   // file (or episode folder) it came from, for errors and provenance
  int64_t record_index = 0;  // record index within source_file
  std::string episode_hint;  // an id the reader can form before decoding (for error messages)
  std::string bytes;         // the raw record, when the format frames records (RLDS); else empty
  // A framing error for this item (e.g. CRC mismatch). Decode() returns it; ingest records the
  // episode as failed and continues with the next item when the framing allows it.
  Status read_status;
};

class ItemCursor {
 public:
  virtual ~ItemCursor() = default;
  // Next item, or nullopt at the end. An error here is fatal for the whole input (e.g. the
  // input folder is unreadable); per-episode problems go into RawItem::read_status instead.
  virtual Result<std::optional<RawItem>> Next() = 0;
  // How many items Next() will yield, when the format says so cheaply (TFDS shard lengths, a
  // folder listing); 0 when unknown. Only used for progress and ETA.
  virtual int64_t expected_items() const { return 0; }
  // Passes over the next n items as Next() would count them, without decoding (a shard starts
  // at its first item); returns how many there were (fewer at the end). Readers override it
  // where they can skip without reading the items' bytes.
  virtual Result<int64_t> Skip(int64_t n) {
    int64_t done = 0;
    for (; done < n; ++done) {
      LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> item, Next());
      if (!item) break;
    }
    return done;
  }
};

// A cursor over items listed up front (the demos of a few HDF5 files, a folder's episode files):
// the readers whose Open() can afford to list everything share it.
class ListCursor : public ItemCursor {
 public:
  explicit ListCursor(std::vector<RawItem> items) : items_(std::move(items)) {}
  Result<std::optional<RawItem>> Next() override {
    if (next_ >= items_.size()) return std::optional<RawItem>();
    return std::optional<RawItem>(items_[next_++]);
  }
  int64_t expected_items() const override { return static_cast<int64_t>(items_.size()); }

 private:
  std::vector<RawItem> items_;
  size_t next_ = 0;
};

class EpisodeReader {
 public:
  virtual ~EpisodeReader() = default;
  virtual std::string name() const = 0;
  // The files whose size and mtime decide whether ingest output is up to date, sorted. Only files
  // that exist: one an index names but the input lacks is that episode's error (ingest calls a
  // listed file it cannot stat "vanished"), and one bad episode must not fail the listing.
  virtual Result<std::vector<std::string>> InputFiles(const std::string& input) const = 0;
  virtual Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const = 0;
  // Thread-safe; called concurrently on different items. Errors name file, episode and step.
  // Returns an episode that passes Episode::ValidateStructure(); its numbers are checked by
  // ingest's Validate() after the post-read fix-ups (pipeline/post_read.h), which may drop
  // trailing non-finite steps.
  virtual Result<Episode> Decode(const RawItem& item) const = 0;
  // The reader's effective options (recipe mapping with defaults filled in), for the manifest.
  virtual nlohmann::json EffectiveOptions() const = 0;
  // Reader-specific counts over the episodes decoded successfully so far (e.g. the steps a no-op
  // filter dropped), written into the ingest manifest's counts.reader. Sums only, so they do
  // not depend on the decode order or thread count.
  virtual nlohmann::json Counts() const { return nlohmann::json::object(); }
};

// Returns true when `input` looks like this format (used to guess the format when the recipe
// does not name one).
using SniffFn = std::function<bool(const std::string& input)>;
using ReaderFactory =
    std::function<Result<std::unique_ptr<EpisodeReader>>(const nlohmann::json& options)>;

struct ReaderRegistration {
  std::string name;
  std::string description;
  SniffFn sniff;
  ReaderFactory create;
};

// The registry (formats/registry/registry.cc lists every reader explicitly).
const std::vector<ReaderRegistration>& RegisteredReaders();
// Creates the reader `name`; an unknown name gives an error listing the known ones.
Result<std::unique_ptr<EpisodeReader>> CreateReader(const std::string& name,
                                                    const nlohmann::json& options);
// Name of the first registered reader whose sniff accepts `input`, or an error listing them all.
Result<std::string> SniffFormat(const std::string& input);

}  // namespace lastcot
