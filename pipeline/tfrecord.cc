#include "pipeline/tfrecord.h"

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstring>

#include <sys/stat.h>

namespace lastcot {
namespace {

// Slicing-by-8 tables for the reflected Castagnoli polynomial: 8 bytes per step instead of 1
// (~4x the bytewise speed). Crc32c uses the SSE4.2 crc32 instruction instead when the CPU has
// it (chosen at run time, so the binary still runs on any x86-64): every byte of every shard
// passes through here, and the table version was 16 % of ingest's time.
using CrcTables = std::array<std::array<uint32_t, 256>, 8>;

constexpr CrcTables MakeCrcTables() {
  CrcTables t{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? (c >> 1) ^ 0x82F63B78u : c >> 1;
    t[0][i] = c;
  }
  for (int s = 1; s < 8; ++s) {
    for (uint32_t i = 0; i < 256; ++i) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xff];
  }
  return t;
}

constexpr CrcTables kCrcTables = MakeCrcTables();

constexpr uint32_t kMaskDelta = 0xa282ead8u;
constexpr size_t kHeaderBytes = 12;  // uint64 length + uint32 masked CRC of the length
constexpr size_t kFooterBytes = 4;   // uint32 masked CRC of the payload
// Payloads are read in chunks of this size so that a length field that passed its CRC but
// points past the end of the file fails after reading what is there, not after allocating it.
constexpr uint64_t kReadChunkBytes = uint64_t{16} << 20;

uint64_t LoadLe64(const unsigned char* p) {
  uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

uint32_t LoadLe32(const unsigned char* p) {
  return uint32_t{p[0]} | uint32_t{p[1]} << 8 | uint32_t{p[2]} << 16 | uint32_t{p[3]} << 24;
}

void StoreLe64(uint64_t v, unsigned char* p) {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<unsigned char>(v >> (8 * i));
}

void StoreLe32(uint32_t v, unsigned char* p) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<unsigned char>(v >> (8 * i));
}

std::string Hex32(uint32_t v) {
  char buf[16];
  std::snprintf(buf, sizeof(buf), "0x%08x", v);
  return buf;
}

#if defined(__x86_64__)
__attribute__((target("sse4.2"))) uint32_t Crc32cSse42(std::string_view data, uint32_t init) {
  const auto* p = reinterpret_cast<const unsigned char*>(data.data());
  size_t n = data.size();
  uint64_t c = ~init;
  for (; n >= 8; p += 8, n -= 8) {
    uint64_t v;
    std::memcpy(&v, p, 8);  // unaligned, little-endian like the table version's LoadLe32
    c = __builtin_ia32_crc32di(c, v);
  }
  uint32_t c32 = static_cast<uint32_t>(c);
  for (; n > 0; ++p, --n) c32 = __builtin_ia32_crc32qi(c32, *p);
  return ~c32;
}

const bool kHaveSse42 = __builtin_cpu_supports("sse4.2");
#endif

}  // namespace

uint32_t Crc32c(std::string_view data, uint32_t init) {
#if defined(__x86_64__)
  if (kHaveSse42) return Crc32cSse42(data, init);
#endif
  return Crc32cPortable(data, init);
}

uint32_t Crc32cPortable(std::string_view data, uint32_t init) {
  const auto& t = kCrcTables;
  const auto* p = reinterpret_cast<const unsigned char*>(data.data());
  size_t n = data.size();
  uint32_t c = ~init;
  while (n >= 8) {
    const uint32_t lo = c ^ LoadLe32(p);
    const uint32_t hi = LoadLe32(p + 4);
    c = t[7][lo & 0xff] ^ t[6][(lo >> 8) & 0xff] ^ t[5][(lo >> 16) & 0xff] ^ t[4][lo >> 24] ^
        t[3][hi & 0xff] ^ t[2][(hi >> 8) & 0xff] ^ t[1][(hi >> 16) & 0xff] ^ t[0][hi >> 24];
    p += 8;
    n -= 8;
  }
  while (n-- > 0) c = (c >> 8) ^ t[0][(c ^ *p++) & 0xff];
  return ~c;
}

uint32_t MaskCrc(uint32_t crc) { return ((crc >> 15) | (crc << 17)) + kMaskDelta; }

uint32_t UnmaskCrc(uint32_t masked) {
  const uint32_t rot = masked - kMaskDelta;
  return (rot >> 17) | (rot << 15);
}

Result<std::unique_ptr<TfRecordReader>> TfRecordReader::Open(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) {
    const int err = errno;
    std::string msg = "file " + path + ": cannot open: " + std::strerror(err);
    return err == ENOENT ? NotFound(std::move(msg)) : IoError(std::move(msg));
  }
  return std::unique_ptr<TfRecordReader>(new TfRecordReader(path, f));
}

TfRecordReader::~TfRecordReader() {
  if (file_ != nullptr) std::fclose(file_);
}

Result<std::optional<uint64_t>> TfRecordReader::ReadHeader(const std::string& where) {
  if (!can_continue_) {
    return DataLoss(where + ": cannot read on after an earlier framing error in this file");
  }
  // Every failure from here on except the payload CRC leaves the position unknown.
  can_continue_ = false;
  unsigned char header[kHeaderBytes];
  const size_t got = std::fread(header, 1, kHeaderBytes, file_);
  if (got == 0 && std::feof(file_)) {
    can_continue_ = true;
    return std::optional<uint64_t>();
  }
  if (std::ferror(file_)) return IoError(where + ": read failed: " + std::strerror(errno));
  if (got < kHeaderBytes) {
    return DataLoss(where + ": truncated header (" + std::to_string(got) + " of " +
                    std::to_string(kHeaderBytes) + " bytes)");
  }
  const uint32_t stored_len_crc = UnmaskCrc(LoadLe32(header + 8));
  const uint32_t len_crc = Crc32c(std::string_view(reinterpret_cast<char*>(header), 8));
  if (stored_len_crc != len_crc) {
    return DataLoss(where + ": length CRC mismatch (stored " + Hex32(stored_len_crc) +
                    ", computed " + Hex32(len_crc) + ")");
  }
  const uint64_t length = LoadLe64(header);
  if (length > kMaxTfRecordBytes) {
    return DataLoss(where + ": record length " + std::to_string(length) + " exceeds the limit of " +
                    std::to_string(kMaxTfRecordBytes) + " bytes");
  }
  return std::optional<uint64_t>(length);
}

std::string TfRecordReader::Where() const {
  return "file " + path_ + ": record " + std::to_string(index_) + " at offset " +
         std::to_string(offset_);
}

Result<bool> TfRecordReader::Next(std::string* payload) {
  const std::string where = Where();
  LASTCOT_ASSIGN_OR_RETURN(std::optional<uint64_t> header, ReadHeader(where));
  if (!header) return false;
  const uint64_t length = *header;

  payload->clear();
  for (uint64_t done = 0; done < length;) {
    const size_t chunk = static_cast<size_t>(std::min(length - done, kReadChunkBytes));
    payload->resize(done + chunk);
    const size_t n = std::fread(payload->data() + done, 1, chunk, file_);
    done += n;
    if (n < chunk) {
      if (std::ferror(file_)) return IoError(where + ": read failed: " + std::strerror(errno));
      return DataLoss(where + ": truncated payload (" + std::to_string(done) + " of " +
                      std::to_string(length) + " bytes)");
    }
  }
  unsigned char footer[kFooterBytes];
  const size_t nf = std::fread(footer, 1, kFooterBytes, file_);
  if (nf < kFooterBytes) {
    if (std::ferror(file_)) return IoError(where + ": read failed: " + std::strerror(errno));
    return DataLoss(where + ": truncated payload CRC (" + std::to_string(nf) + " of " +
                    std::to_string(kFooterBytes) + " bytes)");
  }

  // The length was verified, so the next record starts right after this one even if the
  // payload is corrupt: the caller may skip this record and go on.
  can_continue_ = true;
  ++index_;
  offset_ += kHeaderBytes + length + kFooterBytes;
  const uint32_t stored_crc = UnmaskCrc(LoadLe32(footer));
  const uint32_t crc = Crc32c(*payload);
  if (stored_crc != crc) {
    return DataLoss(where + ": payload CRC mismatch (stored " + Hex32(stored_crc) + ", computed " +
                    Hex32(crc) + ")");
  }
  return true;
}

Result<bool> TfRecordReader::Skip() {
  const std::string where = Where();
  LASTCOT_ASSIGN_OR_RETURN(std::optional<uint64_t> header, ReadHeader(where));
  if (!header) return false;
  const uint64_t length = *header;
  struct stat st {};
  if (::fstat(::fileno(file_), &st) != 0) return IoError(where + ": " + std::strerror(errno));
  const uint64_t end = offset_ + kHeaderBytes + length + kFooterBytes;
  if (end > static_cast<uint64_t>(st.st_size)) return DataLoss(where + ": truncated payload");
  if (::fseeko(file_, static_cast<off_t>(length + kFooterBytes), SEEK_CUR) != 0) {
    return IoError(where + ": seek failed: " + std::strerror(errno));
  }
  can_continue_ = true;
  ++index_;
  offset_ = end;
  return true;
}

std::string FrameTfRecord(std::string_view payload) {
  unsigned char header[kHeaderBytes];
  StoreLe64(payload.size(), header);
  StoreLe32(MaskCrc(Crc32c(std::string_view(reinterpret_cast<char*>(header), 8))), header + 8);
  unsigned char footer[kFooterBytes];
  StoreLe32(MaskCrc(Crc32c(payload)), footer);
  std::string out;
  out.reserve(kHeaderBytes + payload.size() + kFooterBytes);
  out.append(reinterpret_cast<const char*>(header), kHeaderBytes);
  out.append(payload);
  out.append(reinterpret_cast<const char*>(footer), kFooterBytes);
  return out;
}

Status TfRecordWriter::Write(std::string_view payload) {
  const std::string framed = FrameTfRecord(payload);
  if (std::fwrite(framed.data(), 1, framed.size(), file_) != framed.size()) {
    return IoError(std::string("TFRecord write failed: ") + std::strerror(errno));
  }
  return Status::Ok();
}

}  // namespace lastcot
