// TFRecord framing (TensorFlow's record file format), hand-written because Debian has no library
// for it: each record is
//   uint64 length (little endian) | uint32 masked_crc32c(length bytes) | payload |
//   uint32 masked_crc32c(payload)
// with mask(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8. Both CRCs are always checked.
// It is part of the core (pipeline/) because it is also the framing of the workspace's own shards
// (record_store.h: one protobuf per record); formats/rlds reads RLDS/TFDS shards with it.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, TfRecordReader::Open(path));
//   std::string payload;
//   while (true) {
//     LASTCOT_ASSIGN_OR_RETURN(bool more, reader->Next(&payload));
//     if (!more) break;
//   }
#pragma once

#include <cstdint>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "pipeline/status.h"

namespace lastcot {

// CRC-32C (Castagnoli) of data, continuing from `init` (the CRC of what came before).
uint32_t Crc32c(std::string_view data, uint32_t init = 0);
// The table implementation Crc32c falls back to without SSE4.2 (tests compare the two).
uint32_t Crc32cPortable(std::string_view data, uint32_t init = 0);
uint32_t MaskCrc(uint32_t crc);
uint32_t UnmaskCrc(uint32_t masked);

// Records larger than this are refused with an error instead of being allocated: a corrupt length
// field must not make us allocate gigabytes. 1 GiB is far above any real episode record.
inline constexpr uint64_t kMaxTfRecordBytes = uint64_t{1} << 30;

class TfRecordReader {
 public:
  static Result<std::unique_ptr<TfRecordReader>> Open(const std::string& path);
  ~TfRecordReader();
  // Reads the next record into *payload. Returns false at a clean end of file. Errors (truncated
  // header or payload, CRC mismatch, oversized length) name the file, record index and offset.
  // After a payload-CRC error the stream position is still valid (the length was trusted), so the
  // caller may continue with the next record; after a length-CRC error or truncation it may not.
  Result<bool> Next(std::string* payload);
  // Steps over the next record without reading its payload (a seek): the header and its length
  // CRC are checked, the payload CRC is not. It fails where Next() would leave the stream unusable
  // (bad header, truncated record), so Skip() and Next() count the same records.
  Result<bool> Skip();
  // True when the last error left the stream at a valid record boundary.
  bool can_continue() const { return can_continue_; }
  int64_t records_read() const { return index_; }
  const std::string& path() const { return path_; }

 private:
  TfRecordReader(std::string path, std::FILE* f) : path_(std::move(path)), file_(f) {}
  // The next record's length from its checked header; nullopt at a clean end of file.
  Result<std::optional<uint64_t>> ReadHeader(const std::string& where);
  std::string Where() const;  // "file F: record I at offset O", for errors
  std::string path_;
  std::FILE* file_ = nullptr;
  int64_t index_ = 0;   // index of the next record
  uint64_t offset_ = 0; // byte offset of the next record
  bool can_continue_ = true;
};

// The framed bytes of one record (header, payload, footer).
std::string FrameTfRecord(std::string_view payload);

// Writes TFRecord framing to an already open file (the caller owns temp-name/rename).
class TfRecordWriter {
 public:
  explicit TfRecordWriter(std::FILE* f) : file_(f) {}
  Status Write(std::string_view payload);

 private:
  std::FILE* file_;
};

}  // namespace lastcot
