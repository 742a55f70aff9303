// fuzz_tfrecord: TFRecord framing (pipeline/tfrecord.h) on arbitrary bytes. The input is written to
// a scratch file and read back with TfRecordReader, record by record, both CRCs checked. After a
// payload-CRC error the reader says it may continue (can_continue()); the harness then continues,
// as RldsCursor does. Also checks that FrameTfRecord output reads back as the same payload.
//
// Contract checked: no crash, leak, hang or unbounded allocation (records above kMaxTfRecordBytes
// are refused before allocating), every problem an error Status.
#include <cstdint>
#include <cstdlib>
#include <string>
#include <string_view>

#include "fuzz/fuzz_util.h"
#include "pipeline/tfrecord.h"

namespace {

// The input as one framed record must read back as exactly itself, then a clean end of file.
void CheckRoundTrip(const lastcot::fuzz::ScratchFile& file, const uint8_t* data, size_t size) {
  const std::string_view in(reinterpret_cast<const char*>(data), size);
  const std::string framed = lastcot::FrameTfRecord(in);
  file.Write(reinterpret_cast<const uint8_t*>(framed.data()), framed.size());
  auto reader = lastcot::TfRecordReader::Open(file.path());
  if (!reader.ok()) std::abort();
  std::string payload;
  lastcot::Result<bool> first = (*reader)->Next(&payload);
  if (!first.ok() || !*first || payload != in) std::abort();
  lastcot::Result<bool> second = (*reader)->Next(&payload);
  if (!second.ok() || *second) std::abort();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const lastcot::fuzz::ScratchFile file(".tfrecord");
  CheckRoundTrip(file, data, size);
  file.Write(data, size);

  auto reader = lastcot::TfRecordReader::Open(file.path());
  if (!reader.ok()) return 0;
  std::string payload;
  uint64_t total = 0;
  // Each record consumes at least 16 bytes of input, so this loop is bounded by size / 16 + 1;
  // the explicit cap turns a reader that stops advancing into a visible failure instead of a hang.
  for (size_t i = 0; i <= size / 16 + 1; ++i) {
    lastcot::Result<bool> more = (*reader)->Next(&payload);
    if (!more.ok()) {
      if (more.status().message().empty()) std::abort();  // errors must say something
      if (!(*reader)->can_continue()) return 0;
      continue;
    }
    if (!*more) return 0;
    total += payload.size();
    if (total > size) std::abort();  // a record cannot hold more bytes than the file
  }
  std::abort();  // the reader did not reach the end of a finite file
}
