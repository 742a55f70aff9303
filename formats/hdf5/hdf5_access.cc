#include "formats/hdf5/hdf5_access.h"

#include <sys/mman.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <unordered_map>
#include <utility>
#include <vector>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "pipeline/image.h"
#include "pipeline/json_util.h"

namespace lastcot::hdf5 {
namespace {

namespace fs = std::filesystem;

// Turns off HDF5's printing of error stacks to stderr (errors come back as exceptions/Status).
// Call with the mutex held.
void QuietHdf5() {
  static bool done = false;
  if (!done) {
    H5::Exception::dontPrint();
    done = true;
  }
}

// Reads an integer or enum (h5py's bool) element buffer of `type` as doubles.
Result<std::vector<double>> IntegersFromRaw(hid_t native, const std::vector<char>& raw,
                                           size_t count) {
  hid_t base = H5Tget_class(native) == H5T_ENUM ? H5Tget_super(native) : H5Tcopy(native);
  const size_t size = H5Tget_size(base);
  const bool is_signed = H5Tget_sign(base) == H5T_SGN_2;
  H5Tclose(base);
  std::vector<double> out(count);
  for (size_t i = 0; i < count; ++i) {
    const char* p = raw.data() + i * size;
    switch (size) {
      case 1: out[i] = is_signed ? double(*reinterpret_cast<const int8_t*>(p))
                                 : double(*reinterpret_cast<const uint8_t*>(p)); break;
      case 2: { int16_t s; uint16_t u; std::memcpy(&s, p, 2); std::memcpy(&u, p, 2);
                out[i] = is_signed ? s : u; break; }
      case 4: { int32_t s; uint32_t u; std::memcpy(&s, p, 4); std::memcpy(&u, p, 4);
                out[i] = is_signed ? s : u; break; }
      case 8: { int64_t s; uint64_t u; std::memcpy(&s, p, 8); std::memcpy(&u, p, 8);
                out[i] = is_signed ? double(s) : double(u); break; }
      default: return InvalidData("integer elements of " + std::to_string(size) + " bytes");
    }
  }
  return out;
}



// Every value must be one of the enum's members: an unknown value (a bool enum holding 2, a
// label table from another version) is not silently taken as a number.
Status CheckEnumMembers(hid_t native, const std::vector<double>& values) {
  const int n = H5Tget_nmembers(native);
  if (n <= 0) return InvalidData("enum type without members");
  const size_t size = H5Tget_size(native);
  std::vector<char> raw(size);
  std::vector<double> members;
  std::string names;
  for (int i = 0; i < n; ++i) {
    if (H5Tget_member_value(native, static_cast<unsigned>(i), raw.data()) < 0) {
      return DataLoss("cannot read enum member " + std::to_string(i));
    }
    LASTCOT_ASSIGN_OR_RETURN(std::vector<double> v, IntegersFromRaw(native, raw, 1));
    members.push_back(v[0]);
    char* name = H5Tget_member_name(native, static_cast<unsigned>(i));
    if (i < 8) {
      names += (names.empty() ? "" : ", ") + std::string(name ? name : "?") + " = " +
               std::to_string(static_cast<int64_t>(v[0]));
    }
    H5free_memory(name);
  }
  for (size_t i = 0; i < values.size(); ++i) {
    if (std::find(members.begin(), members.end(), values[i]) == members.end()) {
      return InvalidData("element " + std::to_string(i) + " has the unknown enum value " +
                         std::to_string(static_cast<int64_t>(values[i])) + " (members: " + names +
                         (n > 8 ? ", ..." : "") + ")");
    }
  }
  return Status::Ok();
}
}  // namespace

namespace {
constexpr size_t kHugePage = size_t{2} << 20, kLargeBuffer = size_t{4} << 20;

// Under AddressSanitizer buffers are not pooled, so that a use after free of one is still caught
// (a pooled block is never freed, its stale contents would be read silently).
#if defined(__SANITIZE_ADDRESS__)
constexpr bool kPoolReadBuffers = false;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr bool kPoolReadBuffers = false;
#else
constexpr bool kPoolReadBuffers = true;
#endif
#else
constexpr bool kPoolReadBuffers = true;
#endif

// The recycled large read buffers (see ReadBufferAllocator) and the sizes of the large buffers
// handed out, so that a returned block is accounted at its real size.
struct ReadBufferPool {
  std::mutex mu;
  std::vector<std::pair<void*, size_t>> free_blocks;  // least recently freed first
  size_t free_bytes = 0;
  std::unordered_map<void*, size_t> live;  // large blocks in use -> their size
};
ReadBufferPool& Pool() {
  static ReadBufferPool* pool = new ReadBufferPool;  // never destroyed: buffers may outlive exit
  return *pool;
}
}  // namespace

void* AllocateReadBuffer(size_t bytes) {
  if (bytes < kLargeBuffer) {
    void* p = std::malloc(bytes == 0 ? 1 : bytes);
    if (p == nullptr) throw std::bad_alloc();
    return p;
  }
  const size_t rounded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
  ReadBufferPool& pool = Pool();
  std::lock_guard<std::mutex> lock(pool.mu);
  // The smallest pooled block that fits, unless it is more than twice the size asked for.
  auto best = pool.free_blocks.end();
  for (auto it = pool.free_blocks.begin(); it != pool.free_blocks.end(); ++it) {
    if (it->second >= rounded && it->second <= 2 * rounded &&
        (best == pool.free_blocks.end() || it->second < best->second)) {
      best = it;
    }
  }
  if (best != pool.free_blocks.end()) {
    auto [p, size] = *best;
    pool.free_blocks.erase(best);
    pool.free_bytes -= size;
    pool.live.emplace(p, size);
    return p;
  }
  void* p = std::aligned_alloc(kHugePage, rounded);
  if (p == nullptr) throw std::bad_alloc();
  // Advice only: without transparent huge pages the buffer still works with 4 KiB pages.
  ::madvise(p, rounded, MADV_HUGEPAGE);
  pool.live.emplace(p, rounded);
  return p;
}

void FreeReadBuffer(void* p) {
  if (p == nullptr) return;
  ReadBufferPool& pool = Pool();
  std::unique_lock<std::mutex> lock(pool.mu);
  auto it = pool.live.find(p);
  if (it == pool.live.end()) {  // a small buffer, from malloc
    lock.unlock();
    std::free(p);
    return;
  }
  const size_t size = it->second;
  pool.live.erase(it);
  std::vector<void*> drop;
  if (!kPoolReadBuffers || size > kReadBufferPoolBytes) {
    drop.push_back(p);
  } else {
    pool.free_blocks.emplace_back(p, size);
    pool.free_bytes += size;
    while (pool.free_blocks.size() > kReadBufferPoolBlocks ||
           pool.free_bytes > kReadBufferPoolBytes) {
      drop.push_back(pool.free_blocks.front().first);
      pool.free_bytes -= pool.free_blocks.front().second;
      pool.free_blocks.erase(pool.free_blocks.begin());
    }
  }
  lock.unlock();
  for (void* q : drop) std::free(q);
}

bool ReadBufferPoolEnabled() { return kPoolReadBuffers; }

size_t PooledReadBufferBytes() {
  ReadBufferPool& pool = Pool();
  std::lock_guard<std::mutex> lock(pool.mu);
  return pool.free_bytes;
}

std::mutex& Hdf5Mutex() {
  static std::mutex m;
  return m;
}

// The exception's message plus the innermost description on HDF5's error stack (the reason, e.g.
// "truncated file: eof = ..."), when the stack still holds it.
std::string H5Message(const H5::Exception& e) {
  std::string m = e.getDetailMsg();
  if (m.empty()) m = std::string("HDF5 error in ") + e.getFuncName();
  std::string inner;
  H5Ewalk2(
      H5E_DEFAULT, H5E_WALK_UPWARD,
      [](unsigned n, const H5E_error2_t* err, void* out) -> herr_t {
        auto* s = static_cast<std::string*>(out);
        if (n == 0 && err->desc != nullptr) *s = err->desc;
        return 0;
      },
      &inner);
  H5Eclear2(H5E_DEFAULT);
  if (!inner.empty() && inner != m) m += " (" + inner + ")";
  return m;
}
std::filesystem::path NormalisedInput(const std::string& input) {
  std::filesystem::path p = std::filesystem::absolute(std::filesystem::path(input)).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();
  return p;
}

void AddUniqueKey(std::vector<std::string>* keys, const std::string& key) {
  if (!key.empty() && std::find(keys->begin(), keys->end(), key) == keys->end()) keys->push_back(key);
}

bool HasHdf5Extension(const std::string& path) {
  const std::string ext = fs::path(path).extension().string();
  return ext == ".hdf5" || ext == ".h5";
}

// Does `path` (relative to loc) name an existing object? Checks each component, since
// H5Lexists fails when an intermediate group is missing.
bool PathExists(hid_t loc, const std::string& path) {
  size_t pos = 0;
  while (true) {
    size_t slash = path.find('/', pos);
    const std::string prefix = path.substr(0, slash);
    if (prefix.empty() || H5Lexists(loc, prefix.c_str(), H5P_DEFAULT) <= 0) return false;
    if (slash == std::string::npos) break;
    pos = slash + 1;
  }
  return H5Oexists_by_name(loc, path.c_str(), H5P_DEFAULT) > 0;
}

// Opens `file` read-only; the status names the file.
Result<H5::H5File> OpenFile(const std::string& file) {
  QuietHdf5();
  std::error_code ec;
  if (!fs::is_regular_file(file, ec)) return NotFound(file + ": no such file");
  htri_t is = H5Fis_hdf5(file.c_str());
  if (is <= 0) return DataLoss(file + ": not an HDF5 file");
  try {
    return H5::H5File(file, H5F_ACC_RDONLY);
  } catch (const H5::Exception& e) {
    return DataLoss(file + ": cannot open as HDF5 (truncated or damaged?): " + H5Message(e));
  }
}

const char* ClassName(H5T_class_t c) {
  switch (c) {
    case H5T_INTEGER: return "integer";
    case H5T_FLOAT: return "float";
    case H5T_STRING: return "string";
    case H5T_COMPOUND: return "compound";
    case H5T_ENUM: return "enum";
    case H5T_VLEN: return "variable-length";
    case H5T_ARRAY: return "array";
    case H5T_OPAQUE: return "opaque";
    case H5T_REFERENCE: return "reference";
    case H5T_BITFIELD: return "bitfield";
    default: return "unknown";
  }
}

// Any integer, float (float16 included: HDF5 converts) or enum dataset, as doubles. Mutex held.
// Errors name the key.
Result<Array> ReadNumeric(const H5::Group& loc, const std::string& key) {
  if (!PathExists(loc.getId(), key)) return NotFound(key + ": missing");
  try {
    if (loc.childObjType(key) != H5O_TYPE_DATASET) return InvalidData(key + ": not a dataset");
    H5::DataSet ds = loc.openDataSet(key);
    H5::DataSpace space = ds.getSpace();
    Array a;
    a.dims.resize(space.getSimpleExtentNdims());
    if (!a.dims.empty()) space.getSimpleExtentDims(a.dims.data());
    size_t count = 1;
    for (hsize_t d : a.dims) count *= d;
    H5::DataType type = ds.getDataType();
    const H5T_class_t cls = type.getClass();
    if (count == 0) return a;
    if (cls == H5T_FLOAT || cls == H5T_INTEGER) {
      a.values.resize(count);
      ds.read(a.values.data(), H5::PredType::NATIVE_DOUBLE);
    } else if (cls == H5T_ENUM) {
      hid_t native = H5Tget_native_type(type.getId(), H5T_DIR_ASCEND);
      std::vector<char> raw(count * H5Tget_size(native));
      herr_t st = H5Dread(ds.getId(), native, H5S_ALL, H5S_ALL, H5P_DEFAULT, raw.data());
      Result<std::vector<double>> v =
          st < 0 ? Result<std::vector<double>>(DataLoss("cannot read enum values"))
                 : IntegersFromRaw(native, raw, count);
      Status members = v.ok() ? CheckEnumMembers(native, *v) : Status::Ok();
      H5Tclose(native);
      if (!v.ok()) return v.status().WithContext(key);
      if (!members.ok()) return members.WithContext(key);
      a.values = std::move(v).value();
    } else {
      return InvalidData(key + ": has HDF5 type class " + ClassName(cls) + ", expected numbers");
    }
    return a;
  } catch (const H5::Exception& e) {
    return DataLoss(key + ": cannot read: " + H5Message(e));
  }
}

Result<std::vector<hsize_t>> DatasetDims(const H5::Group& loc, const std::string& key) {
  if (!PathExists(loc.getId(), key)) return NotFound(key + ": missing");
  try {
    if (loc.childObjType(key) != H5O_TYPE_DATASET) return InvalidData(key + ": not a dataset");
    H5::DataSpace space = loc.openDataSet(key).getSpace();
    std::vector<hsize_t> dims(space.getSimpleExtentNdims());
    if (!dims.empty()) space.getSimpleExtentDims(dims.data());
    return dims;
  } catch (const H5::Exception& e) {
    return DataLoss(key + ": cannot read: " + H5Message(e));
  }
}

std::string ShapeString(const std::vector<hsize_t>& dims) {
  std::string s;
  for (hsize_t d : dims) s += (s.empty() ? "" : "x") + std::to_string(d);
  return s.empty() ? std::string("scalar") : s;
}

Result<Images> ReadImages(const H5::Group& loc, const std::string& key, int64_t first,
                          int64_t count) {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<hsize_t> dims, DatasetDims(loc, key));
  try {
    H5::DataSet ds = loc.openDataSet(key);
    if (dims.size() != 3 && dims.size() != 4) {
      return InvalidData(key + ": rank " + std::to_string(dims.size()) + " (" +
                         ShapeString(dims) + "), expected images (T, H, W, C) or (T, H, W)");
    }
    if (dims.size() == 4 && dims[3] != 1 && dims[3] != 3 && dims[3] != 4) {
      return InvalidData(key + ": " + ShapeString(dims) + ": expected 1, 3 or 4 channels");
    }
    H5::DataType type = ds.getDataType();
    if (type.getClass() != H5T_INTEGER || type.getSize() != 1) {
      return InvalidData(key + ": images must be uint8, got " + ClassName(type.getClass()) +
                         " of " + std::to_string(type.getSize()) + " bytes");
    }
    const int64_t steps = static_cast<int64_t>(dims[0]);
    if (count < 0) count = steps - first;
    if (first < 0 || first + count > steps) {
      return InvalidArgument(key + ": steps [" + std::to_string(first) + ", " +
                             std::to_string(first + count) + ") out of range for " +
                             std::to_string(steps));
    }
    Images im;
    im.dims = dims;
    im.dims[0] = static_cast<hsize_t>(count);
    size_t n = 1;
    for (hsize_t d : im.dims) n *= d;
    im.pixels.resize(n);
    if (n == 0) return im;
    if (first == 0 && count == steps) {
      ds.read(im.pixels.data(), H5::PredType::NATIVE_UINT8);
      return im;
    }
    // A hyperslab of whole frames: readers go through long episodes a block of steps at a time.
    H5::DataSpace file_space = ds.getSpace();
    std::vector<hsize_t> start(dims.size(), 0);
    start[0] = static_cast<hsize_t>(first);
    file_space.selectHyperslab(H5S_SELECT_SET, im.dims.data(), start.data());
    H5::DataSpace mem_space(static_cast<int>(im.dims.size()), im.dims.data());
    ds.read(im.pixels.data(), H5::PredType::NATIVE_UINT8, mem_space, file_space);
    return im;
  } catch (const H5::Exception& e) {
    return DataLoss(key + ": cannot read: " + H5Message(e));
  }
}

// A string attribute (fixed or variable length); nullopt when absent. Mutex held.
Result<std::optional<std::string>> StringAttr(const H5::H5Object& obj, const std::string& name) {
  try {
    if (!obj.attrExists(name)) return std::optional<std::string>();
    H5::Attribute a = obj.openAttribute(name);
    if (a.getDataType().getClass() != H5T_STRING) {
      return InvalidData("@" + name + ": not a string attribute");
    }
    std::string s;
    a.read(a.getStrType(), s);
    while (!s.empty() && s.back() == '\0') s.pop_back();
    return std::optional<std::string>(s);
  } catch (const H5::Exception& e) {
    return DataLoss("@" + name + ": cannot read: " + H5Message(e));
  }
}

// A scalar numeric / bool (enum) attribute as a double; nullopt when absent. Mutex held.
Result<std::optional<double>> NumberAttr(const H5::H5Object& obj, const std::string& name) {
  try {
    if (!obj.attrExists(name)) return std::optional<double>();
    H5::Attribute a = obj.openAttribute(name);
    H5::DataType type = a.getDataType();
    const H5T_class_t cls = type.getClass();
    if (a.getSpace().getSimpleExtentNpoints() != 1) {
      return InvalidData("@" + name + ": expected one value");
    }
    if (cls == H5T_FLOAT || cls == H5T_INTEGER) {
      double v = 0;
      a.read(H5::PredType::NATIVE_DOUBLE, &v);
      return std::optional<double>(v);
    }
    if (cls == H5T_ENUM) {
      hid_t native = H5Tget_native_type(type.getId(), H5T_DIR_ASCEND);
      std::vector<char> raw(H5Tget_size(native));
      herr_t st = H5Aread(a.getId(), native, raw.data());
      Result<std::vector<double>> v =
          st < 0 ? Result<std::vector<double>>(DataLoss("cannot read"))
                 : IntegersFromRaw(native, raw, 1);
      Status members = v.ok() ? CheckEnumMembers(native, *v) : Status::Ok();
      H5Tclose(native);
      if (!v.ok()) return v.status().WithContext("@" + name);
      if (!members.ok()) return members.WithContext("@" + name);
      return std::optional<double>((*v)[0]);
    }
    return InvalidData("@" + name + ": has HDF5 type class " + ClassName(cls) +
                       ", expected a number");
  } catch (const H5::Exception& e) {
    return DataLoss("@" + name + ": cannot read: " + H5Message(e));
  }
}

std::string LastPart(const std::string& key) {
  size_t slash = key.rfind('/');
  return slash == std::string::npos ? key : key.substr(slash + 1);
}

Result<Key> ParseKey(const Json& v, const std::string& where) {
  Key k;
  if (v.is_string()) {
    k.key = v.get<std::string>();
    return k;
  }
  if (!v.is_object()) return InvalidArgument(where + ": expected a dataset key or {key, names}");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(v, {"key", "names", "pose", "quaternion"}, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "key", &k.key, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "names", &k.names, where));
  if (k.key.empty() && !k.names.empty()) return InvalidArgument(where + ".names: but no key");
  std::string pose = "none";
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "pose", &pose, where));
  LASTCOT_ASSIGN_OR_RETURN(k.pose, ParsePoseLayout(pose, where + ".pose"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "quaternion", &k.quaternion, where));
  if (!k.quaternion.empty() && k.pose != PoseLayout::kPosQuatXyzw &&
      k.pose != PoseLayout::kPosQuatWxyz) {
    return InvalidArgument(where + ".quaternion: needs pose pos_quat_xyzw or pos_quat_wxyz");
  }
  if (k.pose != PoseLayout::kNone && !k.names.empty() &&
      k.names.size() != Last0PoseSuffixes().size()) {
    return InvalidArgument(where + ".names: a pose gives 6 columns (x, y, z, euler_x, euler_y, "
                           "euler_z), the recipe names " + std::to_string(k.names.size()));
  }
  return k;
}

Result<Key> ParseNonStateKey(const Json& v, const std::string& where) {
  LASTCOT_ASSIGN_OR_RETURN(Key k, ParseKey(v, where));
  if (k.pose != PoseLayout::kNone || !k.quaternion.empty()) {
    return InvalidArgument(where + ": pose and quaternion are for state entries only (they make "
                           "LaST0's state columns); for actions from poses put the pose in the "
                           "state and set ingest.derive_actions");
  }
  return k;
}

Json KeyJson(const Key& k) {
  if (k.names.empty() && k.pose == PoseLayout::kNone) return k.key;
  Json j = {{"key", k.key}, {"names", k.names}};
  if (k.pose != PoseLayout::kNone) j["pose"] = PoseLayoutName(k.pose);
  if (!k.quaternion.empty()) j["quaternion"] = k.quaternion;
  return j;
}

Result<DepthFrames> ReadDepth(const H5::Group& loc, const std::string& key, double scale_m) {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<hsize_t> dims, DatasetDims(loc, key));
  if (!(dims.size() == 3 || (dims.size() == 4 && dims[3] == 1))) {
    return InvalidData(key + ": depth of shape " + ShapeString(dims) +
                       ", expected (T, H, W) or (T, H, W, 1)");
  }
  LASTCOT_ASSIGN_OR_RETURN(Array a, ReadNumeric(loc, key));
  DepthFrames d;
  d.height = static_cast<int32_t>(dims[1]);
  d.width = static_cast<int32_t>(dims[2]);
  const size_t frame = static_cast<size_t>(d.height) * d.width;
  d.depth_m.resize(dims[0]);
  for (size_t t = 0; t < dims[0]; ++t) {
    std::vector<float>& out = d.depth_m[t];
    out.resize(frame);
    for (size_t i = 0; i < frame; ++i) {
      const double v = a.values[t * frame + i];
      if (!std::isfinite(v)) {
        return InvalidData(key + ": step " + std::to_string(t) + ": non-finite depth at pixel (" +
                           std::to_string(i % d.width) + ", " + std::to_string(i / d.width) + ")");
      }
      out[i] = static_cast<float>(v * scale_m);
    }
  }
  return d;
}

Result<bool> IsRawImageDataset(const H5::Group& loc, const std::string& key) {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<hsize_t> dims, DatasetDims(loc, key));
  try {
    H5::DataType type = loc.openDataSet(key).getDataType();
    return dims.size() >= 3 && type.getClass() == H5T_INTEGER && type.getSize() == 1;
  } catch (const H5::Exception& e) {
    return DataLoss(key + ": cannot read: " + H5Message(e));
  }
}

namespace {
std::string TrimmedRow(const char* p, size_t n, const std::vector<double>* lengths, size_t t,
                       Status* error, const std::string& key) {
  size_t len = n;
  if (lengths != nullptr) {
    const double l = t < lengths->size() ? (*lengths)[t] : -1;
    if (!(l >= 0 && l <= static_cast<double>(n) && l == std::floor(l))) {
      *error = InvalidData(key + ": step " + std::to_string(t) + ": stored length " +
                           std::to_string(l) + " is not within the row of " + std::to_string(n) +
                           " bytes");
      return {};
    }
    len = static_cast<size_t>(l);
  } else {
    while (len > 0 && p[len - 1] == '\0') --len;
  }
  return std::string(p, len);
}
}  // namespace

Result<std::vector<std::string>> ReadEncoded(const H5::Group& loc, const std::string& key,
                                             const std::vector<double>* lengths) {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<hsize_t> dims, DatasetDims(loc, key));
  try {
    H5::DataSet ds = loc.openDataSet(key);
    H5::DataType type = ds.getDataType();
    const H5T_class_t cls = type.getClass();
    if (dims.empty()) return InvalidData(key + ": a scalar where per-step encoded images are expected");
    const size_t steps = dims[0];
    if (lengths != nullptr && lengths->size() != steps) {
      return InvalidData(key + ": " + std::to_string(lengths->size()) + " stored lengths for " +
                         std::to_string(steps) + " steps");
    }
    std::vector<std::string> out(steps);
    Status error;
    if (cls == H5T_INTEGER && type.getSize() == 1 && dims.size() == 2) {
      // (T, N) zero-padded rows (ALOHA compress=True).
      const size_t n = dims[1];
      std::vector<char> raw(steps * n);
      if (!raw.empty()) ds.read(raw.data(), H5::PredType::NATIVE_UINT8);
      for (size_t t = 0; t < steps && error.ok(); ++t) {
        out[t] = TrimmedRow(raw.data() + t * n, n, lengths, t, &error, key);
      }
    } else if (dims.size() != 1) {
      return InvalidData(key + ": shape " + ShapeString(dims) + " of " + ClassName(cls) +
                         ", expected encoded images (T,) or zero-padded bytes (T, N)");
    } else if (cls == H5T_VLEN) {
      hid_t super = H5Tget_super(type.getId());
      const bool bytes = H5Tget_class(super) == H5T_INTEGER && H5Tget_size(super) == 1;
      H5Tclose(super);
      if (!bytes) return InvalidData(key + ": variable-length elements are not bytes");
      hid_t mem = H5Tvlen_create(H5T_NATIVE_UINT8);
      std::vector<hvl_t> buf(steps);
      herr_t st = steps == 0 ? 0 : H5Dread(ds.getId(), mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data());
      if (st >= 0) {
        for (size_t t = 0; t < steps; ++t) {
          out[t].assign(static_cast<const char*>(buf[t].p), buf[t].len);
        }
        H5::DataSpace space = ds.getSpace();
        H5Dvlen_reclaim(mem, space.getId(), H5P_DEFAULT, buf.data());
      }
      H5Tclose(mem);
      if (st < 0) return DataLoss(key + ": cannot read variable-length bytes");
    } else if (cls == H5T_STRING && H5Tis_variable_str(type.getId()) > 0) {
      // Variable-length strings end at the first NUL: fine for text, not for binary data; JPEG
      // and PNG contain NULs, so such a file cannot hold them intact and this is reported.
      std::vector<char*> buf(steps, nullptr);
      hid_t mem = H5Tcopy(H5T_C_S1);
      H5Tset_size(mem, H5T_VARIABLE);
      herr_t st = steps == 0 ? 0 : H5Dread(ds.getId(), mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf.data());
      if (st >= 0) {
        for (size_t t = 0; t < steps; ++t) out[t] = buf[t] ? buf[t] : "";
        H5::DataSpace space = ds.getSpace();
        H5Dvlen_reclaim(mem, space.getId(), H5P_DEFAULT, buf.data());
      }
      H5Tclose(mem);
      if (st < 0) return DataLoss(key + ": cannot read variable-length strings");
    } else if (cls == H5T_STRING || cls == H5T_OPAQUE) {
      const size_t n = type.getSize();
      std::vector<char> raw(steps * n);
      if (!raw.empty()) {
        if (H5Dread(ds.getId(), type.getId(), H5S_ALL, H5S_ALL, H5P_DEFAULT, raw.data()) < 0) {
          return DataLoss(key + ": cannot read");
        }
      }
      for (size_t t = 0; t < steps && error.ok(); ++t) {
        out[t] = TrimmedRow(raw.data() + t * n, n, lengths, t, &error, key);
      }
    } else {
      return InvalidData(key + ": has HDF5 type class " + ClassName(cls) +
                         ", expected encoded image bytes");
    }
    LASTCOT_RETURN_IF_ERROR(error);
    return out;
  } catch (const H5::Exception& e) {
    return DataLoss(key + ": cannot read: " + H5Message(e));
  }
}

Result<std::optional<std::vector<double>>> NumbersAttr(const H5::H5Object& obj,
                                                       const std::string& name) {
  try {
    if (!obj.attrExists(name)) return std::optional<std::vector<double>>();
    H5::Attribute a = obj.openAttribute(name);
    const H5T_class_t cls = a.getDataType().getClass();
    if (cls != H5T_FLOAT && cls != H5T_INTEGER) {
      return InvalidData("@" + name + ": has HDF5 type class " + ClassName(cls) +
                         ", expected numbers");
    }
    std::vector<double> v(a.getSpace().getSimpleExtentNpoints());
    if (!v.empty()) a.read(H5::PredType::NATIVE_DOUBLE, v.data());
    return std::optional<std::vector<double>>(std::move(v));
  } catch (const H5::Exception& e) {
    return DataLoss("@" + name + ": cannot read: " + H5Message(e));
  }
}

Result<std::string> ReadString(const H5::Group& loc, const std::string& key) {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<hsize_t> dims, DatasetDims(loc, key));
  try {
    H5::DataSet ds = loc.openDataSet(key);
    H5::DataType type = ds.getDataType();
    if (type.getClass() == H5T_VLEN || (type.getClass() == H5T_INTEGER && type.getSize() == 1)) {
      // Text stored as bytes (np.frombuffer(text.encode(), np.uint8) or a vlen uint8 element).
      if (type.getClass() == H5T_VLEN) {
        LASTCOT_ASSIGN_OR_RETURN(std::vector<std::string> v, ReadEncoded(loc, key, nullptr));
        return v.empty() ? std::string() : v[0];
      }
      LASTCOT_ASSIGN_OR_RETURN(Array a, ReadNumeric(loc, key));
      std::string s;
      for (double c : a.values) s.push_back(static_cast<char>(static_cast<uint8_t>(c)));
      while (!s.empty() && s.back() == '\0') s.pop_back();
      return s;
    }
    if (type.getClass() != H5T_STRING) {
      return InvalidData(key + ": has HDF5 type class " + ClassName(type.getClass()) +
                         ", expected a string");
    }
    size_t n = 1;
    for (hsize_t d : dims) n *= d;
    if (n == 0) return std::string();
    H5::StrType st = ds.getStrType();
    std::string s;
    if (dims.empty() || n == 1) {
      ds.read(s, st);
    } else {
      // First element of a string array.
      LASTCOT_ASSIGN_OR_RETURN(std::vector<std::string> v, ReadEncoded(loc, key, nullptr));
      s = v[0];
    }
    while (!s.empty() && s.back() == '\0') s.pop_back();
    return s;
  } catch (const H5::Exception& e) {
    return DataLoss(key + ": cannot read: " + H5Message(e));
  }
}

Result<int64_t> Width(const std::string& key, const Array& a, int64_t steps) {
  if (a.dims.empty()) {
    return InvalidData(key + ": a scalar dataset, expected one row per step (T, ...)");
  }
  if (static_cast<int64_t>(a.dims[0]) != steps) {
    return InvalidData(key + ": has " + std::to_string(a.dims[0]) + " steps (" +
                       ShapeString(a.dims) + "), expected " + std::to_string(steps));
  }
  int64_t w = 1;
  for (size_t i = 1; i < a.dims.size(); ++i) w *= static_cast<int64_t>(a.dims[i]);
  return w;
}

Result<GripperOpen> ParseGripperOpen(const Json& g, const std::string& gw) {
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(g, {"key", "index", "threshold", "open_above"}, gw));
  GripperOpen o;
  LASTCOT_RETURN_IF_ERROR(GetOptional(g, "key", &o.key, gw));
  LASTCOT_RETURN_IF_ERROR(GetOptional(g, "index", &o.index, gw));
  LASTCOT_RETURN_IF_ERROR(GetOptional(g, "threshold", &o.threshold, gw));
  LASTCOT_RETURN_IF_ERROR(GetOptional(g, "open_above", &o.open_above, gw));
  if (o.key.empty()) return InvalidArgument(gw + ".key: required");
  if (o.index < 0) return InvalidArgument(gw + ".index: must be >= 0");
  if (!std::isfinite(o.threshold)) return InvalidArgument(gw + ".threshold: must be finite");
  return o;
}

Json GripperOpenJson(const GripperOpen& g) {
  return {{"key", g.key}, {"index", g.index}, {"threshold", g.threshold}, {"open_above", g.open_above}};
}

Result<std::vector<double>> GripperOpenSignal(const GripperOpen& g, const Array& a, int64_t steps) {
  LASTCOT_ASSIGN_OR_RETURN(int64_t w, Width(g.key, a, steps));
  if (g.index >= w) {
    return InvalidData(g.key + ": gripper_open.index " + std::to_string(g.index) +
                       " is out of range for " + std::to_string(w) + " values per step");
  }
  std::vector<double> out(steps);
  for (int64_t t = 0; t < steps; ++t) {
    const double x = a.values[t * w + g.index];
    out[t] = (g.open_above ? x > g.threshold : x < g.threshold) ? 1.0 : 0.0;
  }
  return out;
}

Result<NamedMatrix> ConcatColumns(const std::vector<const Key*>& keys,
                                  const std::map<std::string, Array>& arrays, int64_t steps) {
  std::vector<std::string> names;
  std::vector<int64_t> widths;
  for (const Key* kp : keys) {
    const Key& key = *kp;
    LASTCOT_ASSIGN_OR_RETURN(int64_t w, Width(key.key, arrays.at(key.key), steps));
    if (key.pose != PoseLayout::kNone) {
      int64_t have = w;
      if (!key.quaternion.empty()) {
        if (w != 3) {
          return InvalidData(key.key + ": has " + std::to_string(w) +
                             " values per step, a position with a separate quaternion needs 3");
        }
        LASTCOT_ASSIGN_OR_RETURN(int64_t qw, Width(key.quaternion, arrays.at(key.quaternion), steps));
        if (qw != 4) {
          return InvalidData(key.quaternion + ": has " + std::to_string(qw) +
                             " values per step, a quaternion needs 4");
        }
        have = 7;
      }
      if (have != PoseLayoutWidth(key.pose)) {
        return InvalidData(key.key + ": has " + std::to_string(w) + " values per step (" +
                           ShapeString(arrays.at(key.key).dims) + "), pose " +
                           PoseLayoutName(key.pose) + " needs " +
                           std::to_string(PoseLayoutWidth(key.pose)));
      }
      const std::vector<std::string>& suffixes = Last0PoseSuffixes();
      for (size_t i = 0; i < suffixes.size(); ++i) {
        names.push_back(key.names.empty() ? LastPart(key.key) + "_" + suffixes[i] : key.names[i]);
      }
      widths.push_back(w);
      continue;
    }
    if (!key.names.empty() && static_cast<int64_t>(key.names.size()) != w) {
      return InvalidData(key.key + ": has " + std::to_string(w) +
                         " values per step, the recipe names " +
                         std::to_string(key.names.size()));
    }
    for (int64_t i = 0; i < w; ++i) {
      names.push_back(key.names.empty() ? LastPart(key.key) + "_" + std::to_string(i)
                                        : key.names[i]);
    }
    widths.push_back(w);
  }
  NamedMatrix m(names, steps);
  int64_t col = 0;
  std::vector<double> pose(16);
  for (size_t k = 0; k < keys.size(); ++k) {
    const Key& key = *keys[k];
    const int64_t w = widths[k];
    const Array& a = arrays.at(key.key);
    const Array* quat = key.quaternion.empty() ? nullptr : &arrays.at(key.quaternion);
    for (int64_t t = 0; t < steps; ++t) {
      const double* v = a.values.data() + t * w;
      if (key.pose == PoseLayout::kNone) {
        for (int64_t i = 0; i < w; ++i) m.at(t, col + i) = v[i];
        continue;
      }
      if (quat != nullptr) {  // position (3) then quaternion (4), as one 7-value pose
        std::copy(v, v + 3, pose.begin());
        std::copy(quat->values.data() + t * 4, quat->values.data() + t * 4 + 4, pose.begin() + 3);
        v = pose.data();
      }
      Result<std::array<double, 6>> s = PoseToLast0State(v, key.pose);
      if (!s.ok()) return s.status().WithContext(key.key + ": step " + std::to_string(t));
      std::copy(s->begin(), s->end(), m.row(t) + col);
    }
    col += key.pose != PoseLayout::kNone ? static_cast<int64_t>(Last0PoseSuffixes().size()) : w;
  }
  return m;
}

Result<std::string> EncodePng(const Images& im, int64_t t, bool flip_x, bool flip_y,
                              bool source_is_bgr) {
  const int h = static_cast<int>(im.dims[1]), w = static_cast<int>(im.dims[2]);
  const int c = im.dims.size() == 4 ? static_cast<int>(im.dims[3]) : 1;
  const uint8_t* src = im.pixels.data() + static_cast<size_t>(t) * h * w * c;
  cv::Mat out(h, w, CV_8UC(c));
  for (int y = 0; y < h; ++y) {
    const int sy = flip_y ? h - 1 - y : y;
    uint8_t* dst = out.ptr<uint8_t>(y);
    for (int x = 0; x < w; ++x) {
      const int sx = flip_x ? w - 1 - x : x;
      const uint8_t* p = src + (static_cast<size_t>(sy) * w + sx) * c;
      uint8_t* q = dst + x * c;
      if (c == 1) {
        q[0] = p[0];
      } else {
        // OpenCV writes BGR(A): swap an RGB source, copy a BGR one.
        q[0] = source_is_bgr ? p[0] : p[2];
        q[1] = p[1];
        q[2] = source_is_bgr ? p[2] : p[0];
        if (c == 4) q[3] = p[3];
      }
    }
  }
  return EncodeImage(".png", out);
}

}  // namespace lastcot::hdf5
