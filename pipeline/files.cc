#include "pipeline/files.h"

#include <openssl/evp.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>

namespace lastcot {
namespace fs = std::filesystem;

Sha256::Sha256() : ctx_(EVP_MD_CTX_new()) {
  EVP_DigestInit_ex(static_cast<EVP_MD_CTX*>(ctx_), EVP_sha256(), nullptr);
}
Sha256::~Sha256() { EVP_MD_CTX_free(static_cast<EVP_MD_CTX*>(ctx_)); }
void Sha256::Update(std::string_view data) {
  EVP_DigestUpdate(static_cast<EVP_MD_CTX*>(ctx_), data.data(), data.size());
}
std::string Sha256::HexDigest() {
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  EVP_DigestFinal_ex(static_cast<EVP_MD_CTX*>(ctx_), md, &len);
  static const char* kHex = "0123456789abcdef";
  std::string out;
  for (unsigned int i = 0; i < len; ++i) {
    out += kHex[md[i] >> 4];
    out += kHex[md[i] & 15];
  }
  return out;
}

std::string Sha256Hex(std::string_view data) {
  Sha256 h;
  h.Update(data);
  return h.HexDigest();
}

Result<std::string> Sha256OfFile(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return IoError("cannot open " + path + ": " + std::strerror(errno));
  Sha256 h;
  std::string buf(1 << 20, '\0');
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), f)) > 0) h.Update({buf.data(), n});
  const bool err = std::ferror(f);
  std::fclose(f);
  if (err) return IoError("read error on " + path);
  return h.HexDigest();
}

Result<std::unique_ptr<AtomicFile>> AtomicFile::Create(const std::string& path) {
  std::string temp = path + ".tmp." + std::to_string(::getpid());
  std::FILE* f = std::fopen(temp.c_str(), "wb");
  if (!f) return IoError("cannot create " + temp + ": " + std::strerror(errno));
  return std::unique_ptr<AtomicFile>(new AtomicFile(path, temp, f));
}

AtomicFile::~AtomicFile() {
  if (file_) std::fclose(file_);
  if (!committed_) std::remove(temp_path_.c_str());
}

Status AtomicFile::Write(std::string_view data) {
  if (std::fwrite(data.data(), 1, data.size(), file_) != data.size()) {
    return IoError("write to " + temp_path_ + " failed: " + std::strerror(errno));
  }
  hash_.Update(data);
  bytes_ += data.size();
  return Status::Ok();
}

Result<FileInfo> AtomicFile::Commit() {
  FileInfo info{path_, bytes_, hash_.HexDigest(), true};
  const bool flushed = std::fflush(file_) == 0 && ::fsync(::fileno(file_)) == 0;
  const int close_rc = std::fclose(file_);
  file_ = nullptr;
  if (!flushed || close_rc != 0) {
    return IoError("cannot finish " + temp_path_ + ": " + std::strerror(errno));
  }
  std::error_code ec;
  if (fs::exists(path_, ec) && fs::file_size(path_, ec) == bytes_) {
    Result<std::string> old = Sha256OfFile(path_);
    if (old.ok() && *old == info.sha256) {
      std::remove(temp_path_.c_str());
      committed_ = true;
      info.rewritten = false;
      return info;
    }
  }
  if (std::rename(temp_path_.c_str(), path_.c_str()) != 0) {
    return IoError("cannot rename " + temp_path_ + " to " + path_ + ": " + std::strerror(errno));
  }
  committed_ = true;
  return info;
}

Status WriteFileAtomic(const std::string& path, std::string_view data, FileInfo* info) {
  LASTCOT_ASSIGN_OR_RETURN(auto f, AtomicFile::Create(path));
  LASTCOT_RETURN_IF_ERROR(f->Write(data));
  LASTCOT_ASSIGN_OR_RETURN(FileInfo i, f->Commit());
  if (info) *info = i;
  return Status::Ok();
}

Result<std::string> ReadFileToString(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open " + path);
  std::string s((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) return IoError("read error on " + path);
  return s;
}

Status MakeDirs(const std::string& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return IoError("cannot create directory " + dir + ": " + ec.message());
  return Status::Ok();
}

Status AppendFileTo(const std::string& path, AtomicFile* out) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return IoError("cannot open " + path + ": " + std::strerror(errno));
  std::string buf(size_t{1} << 20, '\0');
  Status st = Status::Ok();
  while (st.ok()) {
    const size_t n = std::fread(buf.data(), 1, buf.size(), f);
    if (n > 0) st = out->Write(std::string_view(buf.data(), n));
    if (n < buf.size()) {
      if (std::ferror(f)) st = IoError("cannot read " + path + ": " + std::strerror(errno));
      break;
    }
  }
  std::fclose(f);
  return st;
}

Status RemoveStaleTemporaries(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return Status::Ok();
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.find(".tmp.") != std::string::npos || name.ends_with(".tmp")) {
      fs::remove(e.path(), ec);
    }
  }
  return Status::Ok();
}

Status RemoveFilesNotIn(const std::string& dir, const std::string& prefix,
                        const std::vector<std::string>& keep) {
  std::set<std::string> k(keep.begin(), keep.end());
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return Status::Ok();
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.starts_with(prefix) && !k.count(name)) fs::remove(e.path(), ec);
  }
  return Status::Ok();
}

}  // namespace lastcot
