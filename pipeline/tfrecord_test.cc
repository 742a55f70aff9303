#include "pipeline/tfrecord.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

namespace lastcot {
namespace {

namespace fs = std::filesystem;

// A fresh temporary directory per test, removed at the end.
class TfRecordTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string tmpl = (fs::temp_directory_path() / "tfrecord_test_XXXXXX").string();
    ASSERT_NE(mkdtemp(tmpl.data()), nullptr);
    dir_ = tmpl;
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string WriteFile(const std::string& name, const std::string& bytes) {
    const std::string path = (dir_ / name).string();
    std::ofstream(path, std::ios::binary).write(bytes.data(), bytes.size());
    return path;
  }

  fs::path dir_;
};

std::string Frame(const std::vector<std::string>& payloads) {
  char* buf = nullptr;
  size_t size = 0;
  std::FILE* f = open_memstream(&buf, &size);
  TfRecordWriter writer(f);
  for (const std::string& p : payloads) EXPECT_TRUE(writer.Write(p).ok());
  std::fclose(f);
  std::string out(buf, size);
  std::free(buf);
  return out;
}

// Reads every record, continuing after payload-CRC errors like the RLDS cursor does.
struct ReadAll {
  std::vector<std::string> records;     // successfully read, in order
  std::vector<int64_t> record_indices;  // index of each successful record
  std::vector<Status> errors;
  bool clean_eof = false;
};

ReadAll ReadEverything(const std::string& path) {
  ReadAll out;
  auto reader = TfRecordReader::Open(path);
  EXPECT_TRUE(reader.ok()) << reader.status().message();
  if (!reader.ok()) return out;
  std::string payload;
  for (int guard = 0; guard < 1000; ++guard) {
    const int64_t index = (*reader)->records_read();
    Result<bool> more = (*reader)->Next(&payload);
    if (!more.ok()) {
      out.errors.push_back(more.status());
      if (!(*reader)->can_continue()) return out;
      continue;
    }
    if (!*more) {
      out.clean_eof = true;
      return out;
    }
    out.records.push_back(payload);
    out.record_indices.push_back(index);
  }
  ADD_FAILURE() << "reader did not terminate";
  return out;
}

std::vector<std::string> SamplePayloads() {
  std::vector<std::string> p = {"", "a", std::string("\0\x01\x02\xff", 4), std::string(1000, 'x')};
  std::string big(100000, '\0');
  for (size_t i = 0; i < big.size(); ++i) big[i] = static_cast<char>(i * 131 + 7);
  p.push_back(big);
  return p;
}

TEST(Crc32cTest, KnownVectors) {
  EXPECT_EQ(Crc32c("123456789"), 0xE3069283u);
  EXPECT_EQ(Crc32c(""), 0u);
  // RFC 3720 (iSCSI) appendix B.4 vectors.
  EXPECT_EQ(Crc32c(std::string(32, '\0')), 0x8A9136AAu);
  EXPECT_EQ(Crc32c(std::string(32, '\xff')), 0x62A8AB43u);
  std::string ascending(32, '\0');
  for (int i = 0; i < 32; ++i) ascending[i] = static_cast<char>(i);
  EXPECT_EQ(Crc32c(ascending), 0x46DD794Eu);
}

TEST(Crc32cTest, ChainsAcrossPiecesAndAllAlignments) {
  std::string data(1000, '\0');
  for (size_t i = 0; i < data.size(); ++i) data[i] = static_cast<char>(i * 37 + 11);
  const uint32_t whole = Crc32c(data);
  for (size_t cut = 0; cut <= 17; ++cut) {
    EXPECT_EQ(Crc32c(std::string_view(data).substr(cut), Crc32c(data.substr(0, cut))), whole);
  }
}

TEST(Crc32cTest, HardwareAndTableVersionsAgree) {
  std::string data(4099, '\0');
  uint32_t x = 12345;
  for (char& ch : data) {
    x = x * 1103515245u + 12345u;
    ch = static_cast<char>(x >> 24);
  }
  EXPECT_EQ(Crc32cPortable("123456789"), 0xE3069283u);
  for (size_t start : {0, 1, 3, 7}) {
    for (size_t len : {0, 1, 7, 8, 9, 63, 64, 65, 1000, 4092}) {
      const std::string_view piece = std::string_view(data).substr(start, len);
      EXPECT_EQ(Crc32c(piece, 0x1234u), Crc32cPortable(piece, 0x1234u)) << start << " " << len;
    }
  }
}

TEST(Crc32cTest, MaskRoundTrips) {
  for (uint32_t v : {0u, 1u, 0xE3069283u, 0xffffffffu, 0x12345678u}) {
    EXPECT_EQ(UnmaskCrc(MaskCrc(v)), v);
    EXPECT_NE(MaskCrc(v), v);
  }
}

TEST_F(TfRecordTest, RoundTrip) {
  const std::vector<std::string> payloads = SamplePayloads();
  const std::string path = WriteFile("rt.tfrecord", Frame(payloads));
  ReadAll r = ReadEverything(path);
  EXPECT_TRUE(r.errors.empty());
  EXPECT_TRUE(r.clean_eof);
  EXPECT_EQ(r.records, payloads);
}

TEST_F(TfRecordTest, EmptyFileIsCleanEnd) {
  ReadAll r = ReadEverything(WriteFile("empty.tfrecord", ""));
  EXPECT_TRUE(r.clean_eof);
  EXPECT_TRUE(r.records.empty());
}

TEST_F(TfRecordTest, MissingFileIsNotFound) {
  auto reader = TfRecordReader::Open((dir_ / "nope.tfrecord").string());
  ASSERT_FALSE(reader.ok());
  EXPECT_EQ(reader.status().code(), StatusCode::kNotFound);
  EXPECT_NE(reader.status().message().find("nope.tfrecord"), std::string::npos);
}

TEST_F(TfRecordTest, TruncatedPayloadAndHeader) {
  const std::string full = Frame({"first", std::string(50, 'p')});
  const size_t second = 12 + 5 + 4;
  // Payload cut short.
  const std::string path = WriteFile("cut.tfrecord", full.substr(0, second + 12 + 20));
  ReadAll r = ReadEverything(path);
  ASSERT_EQ(r.records.size(), 1u);
  ASSERT_EQ(r.errors.size(), 1u);
  EXPECT_EQ(r.errors[0].code(), StatusCode::kDataLoss);
  const std::string& m = r.errors[0].message();
  EXPECT_NE(m.find("file " + path), std::string::npos) << m;
  EXPECT_NE(m.find("record 1 at offset " + std::to_string(second)), std::string::npos) << m;
  EXPECT_NE(m.find("truncated payload"), std::string::npos) << m;
  // Header cut short.
  r = ReadEverything(WriteFile("cut2.tfrecord", full.substr(0, second + 5)));
  ASSERT_EQ(r.errors.size(), 1u);
  EXPECT_NE(r.errors[0].message().find("truncated header"), std::string::npos);
  // Footer cut short.
  r = ReadEverything(WriteFile("cut3.tfrecord", full.substr(0, full.size() - 1)));
  ASSERT_EQ(r.errors.size(), 1u);
  EXPECT_NE(r.errors[0].message().find("truncated"), std::string::npos);
}

TEST_F(TfRecordTest, FlippedPayloadByteSkipsOnlyThatRecord) {
  std::string bytes = Frame({"zero", "one!", "two"});
  bytes[12 + 4 + 4 + 12 + 2] ^= 0x20;  // inside payload "one!"
  const std::string path = WriteFile("flip.tfrecord", bytes);
  ReadAll r = ReadEverything(path);
  ASSERT_EQ(r.errors.size(), 1u);
  const std::string& m = r.errors[0].message();
  EXPECT_EQ(r.errors[0].code(), StatusCode::kDataLoss);
  EXPECT_NE(m.find("file " + path + ": record 1 at offset 20: payload CRC mismatch (stored 0x"),
            std::string::npos)
      << m;
  EXPECT_NE(m.find(", computed 0x"), std::string::npos) << m;
  EXPECT_EQ(r.records, (std::vector<std::string>{"zero", "two"}));
  EXPECT_EQ(r.record_indices, (std::vector<int64_t>{0, 2}));
  EXPECT_TRUE(r.clean_eof);
}

TEST_F(TfRecordTest, FlippedLengthByteStopsTheFile) {
  std::string bytes = Frame({"zero", "one!", "two"});
  bytes[20] ^= 0x01;  // low byte of record 1's length
  const std::string path = WriteFile("len.tfrecord", bytes);
  auto reader = TfRecordReader::Open(path);
  ASSERT_TRUE(reader.ok());
  std::string payload;
  ASSERT_TRUE((*reader)->Next(&payload).ok());
  Result<bool> second = (*reader)->Next(&payload);
  ASSERT_FALSE(second.ok());
  EXPECT_NE(second.status().message().find("record 1 at offset 20: length CRC mismatch"),
            std::string::npos)
      << second.status().message();
  EXPECT_FALSE((*reader)->can_continue());
  // Reading on is refused rather than returning garbage.
  EXPECT_FALSE((*reader)->Next(&payload).ok());
}

TEST_F(TfRecordTest, OversizedLengthIsRefusedWithoutAllocating) {
  std::string header(12, '\0');
  const uint64_t length = kMaxTfRecordBytes + 1;
  for (int i = 0; i < 8; ++i) header[i] = static_cast<char>(length >> (8 * i));
  const uint32_t crc = MaskCrc(Crc32c(std::string_view(header).substr(0, 8)));
  for (int i = 0; i < 4; ++i) header[8 + i] = static_cast<char>(crc >> (8 * i));
  ReadAll r = ReadEverything(WriteFile("huge.tfrecord", header + "tiny"));
  ASSERT_EQ(r.errors.size(), 1u);
  EXPECT_NE(r.errors[0].message().find("exceeds the limit"), std::string::npos)
      << r.errors[0].message();
}

TEST_F(TfRecordTest, RealBridgeShardHas25Records) {
  const std::string path = std::string(LASTCOT_SHARED_DATA) +
                           "/rlds/bridge_debug/1.0.0/bridge_dataset-train.tfrecord-00000-of-00001";
  if (!fs::exists(path)) GTEST_SKIP() << "real Bridge sample not found at " << path;
  ReadAll r = ReadEverything(path);
  EXPECT_TRUE(r.errors.empty()) << r.errors[0].message();
  EXPECT_TRUE(r.clean_eof);
  EXPECT_EQ(r.records.size(), 25u);
  uint64_t total = 0;
  for (const std::string& rec : r.records) total += 16 + rec.size();
  EXPECT_EQ(total, fs::file_size(path));
}

// Deterministic fuzzing: mutated and truncated copies of a valid file must give either records
// or a clean error, never a crash, a hang or a record that was not in the original.
TEST_F(TfRecordTest, RandomMutationsNeverCrash) {
  const std::vector<std::string> payloads = {"alpha", std::string(300, 'b'), "", "delta-delta",
                                             std::string(2000, '\x07')};
  const std::string valid = Frame(payloads);
  std::mt19937 rng(12345);
  const std::string path = (dir_ / "mutant.tfrecord").string();
  for (int iter = 0; iter < 3000; ++iter) {
    std::string bytes = valid;
    const int kind = iter % 4;
    bool in_place = true;
    if (kind == 0) {  // flip one bit
      bytes[rng() % bytes.size()] ^= static_cast<char>(1u << (rng() % 8));
    } else if (kind == 1) {  // overwrite a few random bytes
      for (int k = 1 + rng() % 4; k > 0; --k)
        bytes[rng() % bytes.size()] = static_cast<char>(rng());
    } else if (kind == 2) {  // truncate anywhere
      bytes.resize(rng() % bytes.size());
      in_place = false;
    } else {  // insert or delete a byte: everything after is misaligned
      const size_t at = rng() % bytes.size();
      if (rng() % 2) {
        bytes.insert(bytes.begin() + at, static_cast<char>(rng()));
      } else {
        bytes.erase(bytes.begin() + at);
      }
      in_place = false;
    }
    std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), bytes.size());
    ReadAll r = ReadEverything(path);
    SCOPED_TRACE("iteration " + std::to_string(iter));
    ASSERT_LE(r.records.size() + r.errors.size(), payloads.size() + 1);
    for (size_t i = 0; i < r.records.size(); ++i) {
      const int64_t index = r.record_indices[i];
      if (in_place || index == static_cast<int64_t>(i)) {
        ASSERT_LT(index, static_cast<int64_t>(payloads.size()));
        ASSERT_EQ(r.records[i], payloads[index]);
      }
    }
    for (const Status& e : r.errors) {
      ASSERT_FALSE(e.ok());
      ASSERT_NE(e.message().find("file " + path + ": record "), std::string::npos) << e.message();
    }
    ASSERT_TRUE(r.clean_eof || !r.errors.empty());
    if (kind == 2 && r.errors.empty()) {
      // A clean end after truncation is only possible at a record boundary.
      size_t boundary = 0;
      for (size_t i = 0; i < r.records.size(); ++i) boundary += 16 + payloads[i].size();
      ASSERT_EQ(bytes.size(), boundary);
    }
  }
}

}  // namespace
}  // namespace lastcot

namespace lastcot {
namespace {

// Skip() counts the records Next() yields, errors included, and stops where Next() must.
TEST(TfRecordSkipTest, SkipCountsWhatNextReads) {
  const std::string dir = ::testing::TempDir();
  std::string good = FrameTfRecord("alpha") + FrameTfRecord(std::string(5000, 'b'));
  std::string bad_payload = FrameTfRecord("charlie");
  bad_payload[12 + 2] ^= 0x01;
  const std::string truncated = FrameTfRecord("delta-delta").substr(0, 17);
  for (const std::string& bytes : {good, good + bad_payload + good, good + truncated}) {
    const std::string path = dir + "/skip.tfrecord";
    std::ofstream(path, std::ios::binary | std::ios::trunc) << bytes;
    auto count = [&](bool skip) {
      auto r = TfRecordReader::Open(path).value();
      int items = 0;
      std::string payload;
      while (true) {
        Result<bool> more = skip ? r->Skip() : r->Next(&payload);
        if (more.ok() && !*more) break;
        ++items;
        if (!more.ok() && !r->can_continue()) break;
      }
      return items;
    };
    EXPECT_EQ(count(true), count(false)) << bytes.size();
  }
}

}  // namespace
}  // namespace lastcot
