#include "formats/webdataset/tar_writer.h"

#include <archive.h>
#include <archive_entry.h>
#include <fcntl.h>
#include <openssl/evp.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>

namespace lastcot {
namespace {

constexpr int kBlockSize = 10240;  // tar record size (GNU tar, Python tarfile, libarchive default)
constexpr uint64_t kTarBlock = 512;

std::string ErrnoMessage(int err) { return std::strerror(err); }

std::string HexDigest(const unsigned char* md, unsigned int len) {
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(len * 2);
  for (unsigned int i = 0; i < len; ++i) {
    out.push_back(kHex[md[i] >> 4]);
    out.push_back(kHex[md[i] & 0xf]);
  }
  return out;
}

std::string Quoted(std::string_view s) { return "\"" + std::string(s) + "\""; }

}  // namespace

// Everything that touches libarchive, the file descriptor and the digest.
struct TarShardWriter::State {
  struct archive* archive = nullptr;
  int fd = -1;
  EVP_MD_CTX* sha = nullptr;
  uint64_t bytes_out = 0;
  bool discard = false;    // set when abandoning: the write callback then drops data
  int write_errno = 0;     // errno of the first failed write(2)
  bool digest_failed = false;

  ~State() {
    if (archive != nullptr) {
      // Abandoned: close (whatever it still writes goes to the discarding callback), then free.
      // Not archive_write_fail + free: libarchive 3.6 then skips the close that frees the client
      // filter's block buffer and leaks 10 KB per abandoned shard (libarchive issue #1568).
      discard = true;
      archive_write_close(archive);
      archive_write_free(archive);
    }
    if (fd >= 0) ::close(fd);
    if (sha != nullptr) EVP_MD_CTX_free(sha);
  }

  static la_ssize_t WriteCallback(struct archive* a, void* client, const void* buffer,
                                  size_t length) {
    auto* s = static_cast<State*>(client);
    if (s->discard) return static_cast<la_ssize_t>(length);
    const char* p = static_cast<const char*>(buffer);
    size_t left = length;
    while (left > 0) {
      ssize_t n = ::write(s->fd, p, left);
      if (n < 0) {
        if (errno == EINTR) continue;
        s->write_errno = errno;
        archive_set_error(a, errno, "write failed: %s", std::strerror(errno));
        return -1;
      }
      p += n;
      left -= static_cast<size_t>(n);
    }
    if (EVP_DigestUpdate(s->sha, buffer, length) != 1) {
      s->digest_failed = true;
      archive_set_error(a, EIO, "sha256 update failed");
      return -1;
    }
    s->bytes_out += length;
    return static_cast<la_ssize_t>(length);
  }
};

Status ValidateTarEntryName(std::string_view name) {
  auto bad = [&](const std::string& why) {
    return InvalidArgument("invalid tar entry name " + Quoted(name) + ": " + why);
  };
  if (name.empty()) return InvalidArgument("invalid tar entry name: empty");
  if (name.front() == '/') return bad("absolute paths are not allowed");
  for (char c : name) {
    auto u = static_cast<unsigned char>(c);
    if (u == 0) return bad("contains a NUL byte");
    if (u < 0x20 || u == 0x7f) return bad("contains a control character");
    if (c == '\\') return bad("contains a backslash");
    if (u >= 0x80) {
      // libarchive converts non-ASCII names through the process locale (and crashes on them in
      // the C locale), so they would make shards locale-dependent.
      return bad("contains a non-ASCII byte (only printable ASCII names are supported)");
    }
  }
  size_t start = 0;
  while (true) {
    size_t slash = name.find('/', start);
    std::string_view comp =
        name.substr(start, slash == std::string_view::npos ? std::string_view::npos : slash - start);
    if (comp.empty()) return bad("empty path component (\"//\" or trailing '/')");
    if (comp == ".") return bad("\".\" path component");
    if (comp == "..") return bad("\"..\" path component");
    if (slash == std::string_view::npos) break;
    start = slash + 1;
  }
  return Status::Ok();
}

TarShardWriter::TarShardWriter(std::string final_path, const Options& options)
    : final_path_(std::move(final_path)),
      temp_path_(final_path_ + ".tmp"),
      options_(options),
      state_(std::make_unique<State>()) {}

TarShardWriter::~TarShardWriter() {
  if (!finished_) Discard();
}

void TarShardWriter::Discard() {
  if (state_ == nullptr) return;
  state_.reset();  // frees the archive without writing anything, closes the fd
  ::unlink(temp_path_.c_str());
}

Status TarShardWriter::Fail(Status status) {
  failed_ = status;
  Discard();
  return status;
}

Result<std::unique_ptr<TarShardWriter>> TarShardWriter::Create(const std::string& final_path) {
  return Create(final_path, Options());
}

Result<std::unique_ptr<TarShardWriter>> TarShardWriter::Create(const std::string& final_path,
                                                               const Options& options) {
  if (final_path.empty()) return InvalidArgument("tar shard: empty output path");
  if (final_path.back() == '/') {
    return InvalidArgument("tar shard: output path " + Quoted(final_path) + " names a directory");
  }
  std::unique_ptr<TarShardWriter> w(new TarShardWriter(final_path, options));
  State& s = *w->state_;
  s.fd = ::open(w->temp_path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (s.fd < 0) {
    int err = errno;
    w->state_.reset();  // nothing was created; do not unlink someone else's file
    w->finished_ = true;
    return IoError("tar shard: cannot create " + Quoted(w->temp_path_) + ": " + ErrnoMessage(err));
  }
  s.sha = EVP_MD_CTX_new();
  if (s.sha == nullptr || EVP_DigestInit_ex(s.sha, EVP_sha256(), nullptr) != 1) {
    return Internal("tar shard: cannot initialise sha256");  // ~w removes the temp file
  }
  s.archive = archive_write_new();
  if (s.archive == nullptr) return Internal("tar shard: archive_write_new failed");
  if (archive_write_set_format_pax_restricted(s.archive) != ARCHIVE_OK ||
      archive_write_set_bytes_per_block(s.archive, kBlockSize) != ARCHIVE_OK ||
      archive_write_set_bytes_in_last_block(s.archive, kBlockSize) != ARCHIVE_OK) {
    return Internal(std::string("tar shard: libarchive setup failed: ") +
                    archive_error_string(s.archive));
  }
  if (archive_write_open(s.archive, &s, nullptr, &State::WriteCallback, nullptr) != ARCHIVE_OK) {
    const char* e = archive_error_string(s.archive);
    return IoError("tar shard " + Quoted(w->temp_path_) + ": open failed: " + (e ? e : "unknown"));
  }
  return w;
}

uint64_t TarShardWriter::estimated_size() const {
  uint64_t raw = entry_bytes_ + 2 * kTarBlock;  // end-of-archive marker
  return (raw + kBlockSize - 1) / kBlockSize * kBlockSize;
}

Status TarShardWriter::AddFile(std::string_view name, std::string_view bytes) {
  if (!failed_.ok()) return failed_;
  if (finished_) {
    return InvalidArgument("tar shard " + Quoted(final_path_) + ": AddFile after Finish");
  }
  LASTCOT_RETURN_IF_ERROR(ValidateTarEntryName(name));
  std::string key(name);
  if (names_.count(key) != 0) {
    return InvalidArgument("tar shard " + Quoted(final_path_) + ": duplicate entry name " +
                           Quoted(name));
  }
  State& s = *state_;
  auto archive_error = [&](const char* what) {
    const char* e = archive_error_string(s.archive);
    std::string msg = "tar shard " + Quoted(temp_path_) + ": entry " + Quoted(name) + ": " + what +
                      ": " + (e ? e : "unknown error");
    return s.write_errno != 0 ? IoError(msg) : Internal(msg);
  };

  struct archive_entry* entry = archive_entry_new();
  if (entry == nullptr) return Fail(Internal("tar shard: archive_entry_new failed"));
  archive_entry_copy_pathname(entry, key.c_str());  // printable ASCII only, see above
  archive_entry_set_filetype(entry, AE_IFREG);
  archive_entry_set_perm(entry, 0644);
  archive_entry_set_size(entry, static_cast<la_int64_t>(bytes.size()));
  archive_entry_set_mtime(entry, static_cast<time_t>(options_.mtime), 0);
  archive_entry_set_uid(entry, 0);
  archive_entry_set_gid(entry, 0);
  int r = archive_write_header(s.archive, entry);
  archive_entry_free(entry);
  // ARCHIVE_WARN would mean libarchive altered the entry (e.g. could not translate the name).
  if (r != ARCHIVE_OK) return Fail(archive_error("writing the header failed"));

  const char* p = bytes.data();
  size_t left = bytes.size();
  while (left > 0) {
    la_ssize_t n = archive_write_data(s.archive, p, left);
    if (n <= 0) return Fail(archive_error("writing data failed"));
    p += n;
    left -= static_cast<size_t>(n);
  }
  if (archive_write_finish_entry(s.archive) != ARCHIVE_OK) {
    return Fail(archive_error("finishing the entry failed"));
  }
  names_.insert(std::move(key));
  ++num_entries_;
  // Header (plus a pax header for long names, which this estimate ignores) and padded data.
  entry_bytes_ += kTarBlock + (bytes.size() + kTarBlock - 1) / kTarBlock * kTarBlock;
  return Status::Ok();
}

Result<ShardInfo> TarShardWriter::Finish() {
  if (!failed_.ok()) return failed_;
  if (finished_) return InvalidArgument("tar shard " + Quoted(final_path_) + ": Finish called twice");
  State& s = *state_;
  if (archive_write_close(s.archive) != ARCHIVE_OK) {
    const char* e = archive_error_string(s.archive);
    std::string msg = "tar shard " + Quoted(temp_path_) + ": closing the archive failed: " +
                      (e ? e : "unknown error");
    return Fail(s.write_errno != 0 ? IoError(msg) : Internal(msg));
  }
  archive_write_free(s.archive);
  s.archive = nullptr;

  if (::fsync(s.fd) != 0) {
    int err = errno;
    return Fail(IoError("tar shard " + Quoted(temp_path_) + ": fsync failed: " + ErrnoMessage(err)));
  }
  int fd = s.fd;
  s.fd = -1;
  if (::close(fd) != 0) {
    int err = errno;
    return Fail(IoError("tar shard " + Quoted(temp_path_) + ": close failed: " + ErrnoMessage(err)));
  }
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int md_len = 0;
  if (EVP_DigestFinal_ex(s.sha, md, &md_len) != 1) {
    return Fail(Internal("tar shard: sha256 finalisation failed"));
  }
  if (::rename(temp_path_.c_str(), final_path_.c_str()) != 0) {
    int err = errno;
    return Fail(IoError("tar shard: cannot rename " + Quoted(temp_path_) + " to " +
                        Quoted(final_path_) + ": " + ErrnoMessage(err)));
  }
  ShardInfo info;
  info.path = final_path_;
  info.num_bytes = s.bytes_out;
  info.sha256 = HexDigest(md, md_len);
  info.num_entries = num_entries_;
  finished_ = true;
  state_.reset();
  return info;
}

Status ValidateSampleKey(std::string_view key) {
  if (key.empty()) return InvalidArgument("invalid WebDataset key: empty");
  if (key.find('.') != std::string_view::npos) {
    return InvalidArgument("invalid WebDataset key " + Quoted(key) +
                           ": contains '.' (WebDataset splits names at the first '.')");
  }
  Status st = ValidateTarEntryName(key);
  if (!st.ok()) return InvalidArgument("invalid WebDataset key " + Quoted(key) + ": " + st.message());
  return Status::Ok();
}

Status ValidateSampleExtension(std::string_view ext) {
  auto bad = [&](const std::string& why) {
    return InvalidArgument("invalid WebDataset extension " + Quoted(ext) + ": " + why);
  };
  if (ext.empty()) return InvalidArgument("invalid WebDataset extension: empty");
  if (ext.find('/') != std::string_view::npos) return bad("contains '/'");
  if (ext.front() == '.' || ext.back() == '.' || ext.find("..") != std::string_view::npos) {
    return bad("empty dot-separated part");
  }
  return Status::Ok();
}

Status WebDatasetSampleWriter::AddSample(
    std::string_view key, const std::vector<std::pair<std::string, std::string>>& files) {
  LASTCOT_RETURN_IF_ERROR(ValidateSampleKey(key));
  std::string k(key);
  if (files.empty()) return InvalidArgument("WebDataset sample " + Quoted(key) + ": no files");
  if (keys_.count(k) != 0) {
    return InvalidArgument("WebDataset sample " + Quoted(key) +
                           ": key already used in this shard");
  }
  std::unordered_set<std::string_view> exts;
  for (const auto& [ext, bytes] : files) {
    Status st = ValidateSampleExtension(ext);
    if (!st.ok()) return std::move(st).WithContext("WebDataset sample " + Quoted(key));
    if (!exts.insert(ext).second) {
      return InvalidArgument("WebDataset sample " + Quoted(key) + ": extension " + Quoted(ext) +
                             " given twice");
    }
    std::string name = k + "." + ext;
    Status name_st = ValidateTarEntryName(name);
    if (!name_st.ok()) return std::move(name_st).WithContext("WebDataset sample " + Quoted(key));
    if (shard_->HasEntry(name)) {
      return InvalidArgument("WebDataset sample " + Quoted(key) + ": entry " + Quoted(name) +
                             " already in the shard");
    }
  }
  for (const auto& [ext, bytes] : files) {
    Status st = shard_->AddFile(k + "." + ext, bytes);
    if (!st.ok()) return std::move(st).WithContext("WebDataset sample " + Quoted(key));
  }
  keys_.insert(std::move(k));
  ++num_samples_;
  return Status::Ok();
}

}  // namespace lastcot
