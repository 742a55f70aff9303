#include "pipeline/record_store.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>

namespace lastcot {
namespace {
namespace fs = std::filesystem;

TEST(ShardedRecordReader, SkipCrossesFilesAndCountsLikeNext) {
  const fs::path dir = fs::temp_directory_path() / ("lastcot_records_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  ShardedRecordWriter w(dir.string(), "r", {2, int64_t{1} << 30});
  for (int i = 0; i < 5; ++i) ASSERT_TRUE(w.Add("record " + std::to_string(i)).ok());
  auto shards = w.Finish();
  ASSERT_TRUE(shards.ok());
  std::vector<std::string> files;
  for (const ShardFile& s : *shards) files.push_back(s.file);
  ASSERT_EQ(files.size(), 3u);
  for (int skip = 0; skip <= 5; ++skip) {
    ShardedRecordReader r(dir.string(), files);
    ASSERT_TRUE(r.Skip(skip).ok()) << skip;
    std::string rec;
    for (int i = skip; i < 5; ++i) {
      ASSERT_TRUE(r.Next(&rec).value());
      EXPECT_EQ(rec, "record " + std::to_string(i));
    }
    EXPECT_FALSE(r.Next(&rec).value());
  }
  ShardedRecordReader r(dir.string(), files);
  const Status st = r.Skip(6);
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("fewer"), std::string::npos) << st.ToString();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace lastcot
