// HDF5 access shared by the HDF5 readers (robomimic_reader.cc, teleop_reader.cc) and the HDF5
// ingest benchmark: typed reads of numeric, image and encoded-byte datasets and of attributes,
// with errors that name the dataset, plus the recipe's {key, names} dataset selector.
//
// Debian's HDF5 is the serial build, which is not thread-safe: every function taking an H5 object
// must be called with Hdf5Mutex() held. Readers read a whole episode under the lock, then do the
// expensive work (image rotation, PNG/JPEG coding) outside it.
//
// Usage:
//   std::lock_guard<std::mutex> lock(hdf5::Hdf5Mutex());
//   LASTCOT_ASSIGN_OR_RETURN(H5::H5File f, hdf5::OpenFile(path));
//   LASTCOT_ASSIGN_OR_RETURN(hdf5::Array qpos, hdf5::ReadNumeric(f, "observations/qpos"));
#pragma once

#include <H5Cpp.h>

#include <cstdint>
#include <cstdlib>
#include <new>
#include <utility>
#include <mutex>
#include <optional>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/episode.h"
#include "pipeline/geometry.h"
#include "pipeline/status.h"

namespace lastcot::hdf5 {

// The one lock around every HDF5 call in the process.
std::mutex& Hdf5Mutex();

// The exception's message plus the innermost reason on HDF5's error stack ("truncated file: eof =
// ..."), when the stack still holds it.
std::string H5Message(const H5::Exception& e);

// Is this a ".hdf5" / ".h5" path?
bool HasHdf5Extension(const std::string& path);

// The input path absolute and normalised, without a trailing '/' (the readers' file names are
// relative to it).
std::filesystem::path NormalisedInput(const std::string& input);

// Appends a dataset key to the keys a reader needs, unless empty or already there.
void AddUniqueKey(std::vector<std::string>* keys, const std::string& key);

// Does `path` (relative to loc, '/'-separated) name an existing object? Checks each component,
// since H5Lexists fails when an intermediate group is missing.
bool PathExists(hid_t loc, const std::string& path);

// Opens `file` read-only (and turns off HDF5's printing of error stacks); the status names the
// file: "no such file", "not an HDF5 file", "cannot open as HDF5 (truncated or damaged?)".
Result<H5::H5File> OpenFile(const std::string& file);

// The dataset's dimensions; errors when `key` is missing or not a dataset.
Result<std::vector<hsize_t>> DatasetDims(const H5::Group& loc, const std::string& key);
// "50x128x128x3" ("scalar" for rank 0), for messages.
std::string ShapeString(const std::vector<hsize_t>& dims);

// HDF5 type class name for messages ("integer", "compound", ...).
const char* ClassName(H5T_class_t c);

struct Array {
  std::vector<hsize_t> dims;
  std::vector<double> values;  // row-major, all elements
};

// Any integer, float (float16 included: HDF5 converts) or enum (h5py's bool) dataset, as doubles.
// Errors name the key.
Result<Array> ReadNumeric(const H5::Group& loc, const std::string& key);

// Allocator of large read buffers. Elements are left uninitialised (HDF5 overwrites them all),
// and buffers of 4 MiB or more are 2 MiB-aligned and marked MADV_HUGEPAGE, as NumPy does for
// large arrays: with 4 KiB pages, a fresh 15 MB camera dataset costs ~3,700 page faults per demo,
// which made reading into arrays slower than h5py (docs/benchmarks.md).
//
// Large buffers are also recycled: a freed one goes to a small process-wide pool (at most
// kReadBufferPoolBlocks blocks and kReadBufferPoolBytes in all, least recently freed dropped
// first), and the next allocation it fits (no more than twice the size asked for) takes it back.
// Readers read demo after demo of the same shape, so from the second demo on HDF5's copy lands in
// pages that are already mapped: faulting in (and zeroing) fresh pages, even 2 MiB ones, took
// about half the raw read's time on this project's VM, and its cost varies from run to run with
// what the kernel hands out (docs/benchmarks.md, "HDF5").
template <typename T>
struct ReadBufferAllocator {
  using value_type = T;
  ReadBufferAllocator() = default;
  template <typename U>
  ReadBufferAllocator(const ReadBufferAllocator<U>&) {}
  T* allocate(size_t n);
  void deallocate(T* p, size_t n);
  template <typename U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;  // default-initialise: no zero fill
  }
  template <typename U, typename... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
  template <typename U>
  bool operator==(const ReadBufferAllocator<U>&) const { return true; }
};
// The pool's bounds: enough for the buffers in flight of two readers' threads (two cameras of a
// LIBERO demo at 128x128 are 2 x 15 MB; a teleop block of 32 steps of four 640x480 cameras is
// 4 x 29.5 MB), small enough that the memory held idle after ingest stays modest.
inline constexpr size_t kReadBufferPoolBlocks = 8;
inline constexpr size_t kReadBufferPoolBytes = size_t{256} << 20;
// A buffer of at least `bytes`: a pooled one when one fits, else aligned + MADV_HUGEPAGE when
// large; throws bad_alloc. Thread-safe (the pool has its own mutex, not Hdf5Mutex()).
void* AllocateReadBuffer(size_t bytes);
// Returns a buffer of AllocateReadBuffer to the pool (large ones) or to malloc.
void FreeReadBuffer(void* p);
// Bytes of the buffers the pool holds now (for tests and benchmarks).
size_t PooledReadBufferBytes();
// False in AddressSanitizer builds, where freed buffers go straight back to the allocator so that
// a use after free is still reported.
bool ReadBufferPoolEnabled();
template <typename T>
T* ReadBufferAllocator<T>::allocate(size_t n) {
  return static_cast<T*>(AllocateReadBuffer(n * sizeof(T)));
}
template <typename T>
void ReadBufferAllocator<T>::deallocate(T* p, size_t) {
  FreeReadBuffer(p);
}
using PixelBuffer = std::vector<uint8_t, ReadBufferAllocator<uint8_t>>;

struct Images {
  std::vector<hsize_t> dims;  // T, H, W[, C]
  PixelBuffer pixels;
};

// A uint8 image dataset (T, H, W, C) with C in 1, 3, 4, or (T, H, W): `count` steps from `first`
// (count -1 = to the end); the result's dims[0] is the number of steps read.
Result<Images> ReadImages(const H5::Group& loc, const std::string& key, int64_t first = 0,
                          int64_t count = -1);

// A uint16 / float depth dataset (T, H, W) [or (T, H, W, 1)], converted to metres as float32:
// value * scale_m (a 0 stays 0 = no measurement). Non-finite values are an error naming the step.
struct DepthFrames {
  int32_t height = 0, width = 0;
  std::vector<std::vector<float>> depth_m;  // per step, row-major
};
Result<DepthFrames> ReadDepth(const H5::Group& loc, const std::string& key, double scale_m);

// Per-step encoded byte strings (JPEG/PNG files) stored as
//   - variable-length uint8 sequences, shape (T,) (h5py special_dtype(vlen=np.uint8): RoboMIND),
//   - fixed or variable-length strings / opaque elements (T,) (np.bytes_, np.void),
//   - a uint8 matrix (T, N) of zero-padded rows (ALOHA's compressed layout).
// Fixed-size rows are cut to `lengths[t]` when given (ALOHA's /compress_len row of the camera),
// else trailing zero bytes are removed (safe for JPEG, which ends in FF D9, and PNG, whose IEND
// chunk ends in AE 42 60 82).
Result<std::vector<std::string>> ReadEncoded(const H5::Group& loc, const std::string& key,
                                             const std::vector<double>* lengths);

// Is the dataset at `key` a uint8 (T, H, W[, C]) image array (true) or an encoded-bytes dataset
// (false)? Errors when missing.
Result<bool> IsRawImageDataset(const H5::Group& loc, const std::string& key);

// A string attribute (fixed or variable length); nullopt when absent.
Result<std::optional<std::string>> StringAttr(const H5::H5Object& obj, const std::string& name);
// A scalar numeric / bool (enum) attribute; nullopt when absent.
Result<std::optional<double>> NumberAttr(const H5::H5Object& obj, const std::string& name);
// A numeric attribute of any size (intrinsics stored as 9 or 4 numbers); nullopt when absent.
Result<std::optional<std::vector<double>>> NumbersAttr(const H5::H5Object& obj,
                                                       const std::string& name);
// A string dataset: scalar or the first element of (N,); fixed or variable length.
Result<std::string> ReadString(const H5::Group& loc, const std::string& key);

// ---- no lock needed below ----

// A recipe's dataset selector: a key relative to the episode's group, and optional column names.
struct Key {
  std::string key;                 // "" = not read
  std::vector<std::string> names;  // empty = "<last key part>_<i>" (with a pose: "_x", ...)
  // A pose to convert to LaST0's state (pipeline/geometry.h PoseToLast0State): the per-step values
  // (trailing dims flattened) are a 4x4 matrix (16) or position + quaternion (7), and become 6
  // columns x, y, z, euler_x, euler_y, euler_z (Euler xyz wrapped to [0, 2 pi)). kNone = as stored.
  PoseLayout pose = PoseLayout::kNone;
  // With a pos_quat pose: the dataset of the quaternion (T, 4) when `key` holds the position
  // (T, 3) alone (robomimic's obs/eef_pos + obs/eef_quat); "" = both in `key` (T, 7).
  std::string quaternion = "";
};
// "obs/ee_pos" or {key: obs/ee_pos, names: [x, y, z], pose: none|matrix|pos_quat_xyzw|
// pos_quat_wxyz, quaternion: obs/ee_quat}; `where` names the option in errors.
Result<Key> ParseKey(const nlohmann::json& v, const std::string& where);
// ParseKey for an action or joint-velocity entry: `pose` and `quaternion` are state-only (they make
// LaST0's state columns) and are an error here naming `where` (actions from poses:
// ingest.derive_actions).
Result<Key> ParseNonStateKey(const nlohmann::json& v, const std::string& where);
nlohmann::json KeyJson(const Key& k);
std::string LastPart(const std::string& key);

// Episode::gripper_open from a dataset: 1 when element `index` of the (flattened) per-step value
// is > threshold (open_above) or < threshold (!open_above). Recipe form:
// {key, index: 0, threshold: 0.0, open_above: false} (LIBERO / robosuite: {key: actions, index: 6}).
struct GripperOpen {
  std::string key;
  int64_t index = 0;
  double threshold = 0.0;
  bool open_above = false;
};
Result<GripperOpen> ParseGripperOpen(const nlohmann::json& j, const std::string& where);
nlohmann::json GripperOpenJson(const GripperOpen& g);
// The per-step signal; errors name the dataset (wrong rank / rows, index out of range).
Result<std::vector<double>> GripperOpenSignal(const GripperOpen& g, const Array& a, int64_t steps);

// Values per step of a (T, ...) array: 1 for (T), else the product of the trailing dimensions
// ((T, 4, 4) -> 16, flattened row-major); checks that it has `steps` rows.
Result<int64_t> Width(const std::string& key, const Array& a, int64_t steps);

// The named (steps x sum D) matrix of `keys`' arrays concatenated column-wise; a key with a pose
// contributes its 6 converted columns.
// `arrays` holds every key's dataset (and every pose's quaternion dataset) by key.
Result<NamedMatrix> ConcatColumns(const std::vector<const Key*>& keys,
                                  const std::map<std::string, Array>& arrays, int64_t steps);

// Image `t` of `im` as a lossless PNG: rotated by 180 degrees (flip_x and flip_y), flipped
// vertically (flip_y), and with R and B swapped when the source is BGR.
Result<std::string> EncodePng(const Images& im, int64_t t, bool flip_x, bool flip_y,
                              bool source_is_bgr);

}  // namespace lastcot::hdf5
