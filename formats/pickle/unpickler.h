// A safe Python pickle decoder: it turns pickle bytes (protocols 0-5) into a tree of plain values
// and never executes anything.
//
// Python's own unpickler calls whatever `module.name` the pickle names (`os.system` included);
// this one knows a short allowlist of globals and *interprets* them as data constructors:
//   numpy.core.multiarray._reconstruct + BUILD, numpy.core.numeric._frombuffer (protocol 5),
//   numpy.dtype, numpy.ndarray   -> Kind::kNdArray (C order, little-endian, see NdArray)
//   numpy.core.multiarray.scalar -> kBool / kInt / kFloat (other scalar types: a 0-d kNdArray)
//   numpy._core.* (numpy >= 2)   -> the same
//   _codecs.encode(str, 'latin1'), builtins.bytes(), builtins.bytearray(b) -> kBytes (how
//                                   protocols 0-4 spell bytes; bytes(n) is refused)
//   (Python 2 names __builtin__ / copy_reg are read as builtins / copyreg, as Python 3 does.)
//   rlbench.demo.Demo, rlbench.backend.observation.Observation -> kObject {class, args, state}
// Any other global is an InvalidData error naming it ("forbidden pickle global 'os.system'").
//
// Every size is checked against the bytes actually left before anything is allocated, and the
// limits below bound the memo, the stacks, the node count, the expanded size and the nesting, so a
// hostile or corrupt file gives an error, never a crash, a hang or a huge allocation. Errors carry
// the byte offset of the offending opcode: "pickle byte 17: forbidden pickle global 'os.system'".
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(pickle::Document doc, pickle::Unpickle(bytes));
//   const pickle::Value* obs = doc.root().Find("_observations");   // Demo's state dict
//   if (obs == nullptr || obs->kind != pickle::Kind::kList) return InvalidData("...");
//   const pickle::Value* pose = obs->items[0]->Find("gripper_pose");
//   LASTCOT_ASSIGN_OR_RETURN(std::vector<double> xyzq, pose->array->ToDoubles());
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "pipeline/status.h"

namespace lastcot::pickle {

enum class Kind {
  kNone,
  kBool,
  kInt,  // fits int64 (a larger Python int is an error)
  kFloat,
  kString,  // UTF-8
  kBytes,   // bytes and bytearray
  kList,
  kTuple,
  kSet,     // set and frozenset, in pickled order
  kDict,    // ordered (key, value) pairs as pickled
  kObject,  // an allowlisted class instance: class_name, args, state
  kNdArray,
  kDtype,   // a numpy dtype appearing as a value of its own
  kGlobal,  // an allowlisted class or function referenced as a value (e.g. numpy.ndarray)
};
const char* KindName(Kind kind);

// A numpy dtype. Only plain (non-structured) dtypes are supported.
struct Dtype {
  char byte_order = '|';  // '<', '>' or '|' (not applicable)
  char kind = 'u';        // numpy kind: b i u f c S U V O
  int64_t itemsize = 1;   // bytes per element
  // numpy's dtype.str, e.g. "<f8", "|u1", "|b1", "|O", "<U5" (U counts characters).
  std::string str() const;
};

struct Value;

// A numpy array, normalised: data is C order and little-endian whatever the pickle said
// (big-endian and Fortran-order arrays are converted), so `dtype.byte_order` is never '>'.
struct NdArray {
  Dtype dtype;
  std::vector<int64_t> shape;
  std::string data;                   // size() * dtype.itemsize bytes; empty for object arrays
  std::vector<const Value*> objects;  // object arrays (kind 'O'): the elements in C order

  int64_t size() const;  // number of elements (product of shape; 1 for a 0-d array)
  // The elements as doubles (kinds b, i, u, f up to 8 bytes); an error naming the dtype otherwise.
  Result<std::vector<double>> ToDoubles() const;
};

// One node of the decoded value graph. Nodes are owned by their Document; the memo can make one
// node appear in several places (shared, as in Python), but the graph is always acyclic and at
// most Limits::max_depth deep, so plain recursion over it terminates.
struct Value {
  Kind kind = Kind::kNone;
  bool boolean = false;             // kBool
  int64_t integer = 0;              // kInt
  double number = 0.0;              // kFloat
  std::string text;                 // kString, kBytes; kObject / kGlobal: "module.name"
  std::vector<const Value*> items;  // kList, kTuple, kSet
  std::vector<std::pair<const Value*, const Value*>> entries;  // kDict
  const Value* args = nullptr;     // kObject: the constructor arguments (a tuple)
  const Value* state = nullptr;    // kObject: what BUILD set (usually a dict); nullptr when none
  std::unique_ptr<NdArray> array;  // kNdArray
  Dtype dtype;                     // kDtype

  // Dict lookup by string key; on a kObject it looks in the state dict (an object's attributes).
  // With duplicate keys the last one wins, as in Python. nullptr when absent or not a mapping.
  const Value* Find(std::string_view key) const;
  bool is_number() const {
    return kind == Kind::kBool || kind == Kind::kInt || kind == Kind::kFloat;
  }
  double AsDouble() const;  // bool, int or float as a double; 0 for anything else
};

struct Limits {
  // Why these numbers: RLBench's low_dim_obs.pkl (70 steps) has ~300 memo entries, ~6k nodes and
  // nesting 7; the limits leave orders of magnitude of room while keeping the worst case of a
  // hostile file at a few hundred MB.
  int64_t max_memo_entries = 1 << 20;
  int64_t max_stack = 1 << 20;  // values on the stack at once
  int64_t max_marks = 4096;     // nested MARKs
  int64_t max_nodes = 1 << 22;  // values created
  int max_depth = 256;          // nesting of the result
  // Bytes produced beyond the input itself (byte-swapped / reordered arrays, latin1 conversions):
  // at most expansion_factor x input size + expansion_slack.
  int64_t expansion_factor = 4;
  int64_t expansion_slack = 1 << 20;
};

// The decoded pickle: owns every node, so pointers into it stay valid while it lives (moving the
// Document keeps them valid too).
class Document {
 public:
  Document() = default;
  Document(Document&&) = default;
  Document& operator=(Document&&) = default;
  const Value& root() const { return *root_; }

 private:
  friend class Unpickler;
  std::vector<std::unique_ptr<Value>> nodes_;
  const Value* root_ = nullptr;
};

// Decodes one pickle (up to its STOP opcode; trailing bytes are ignored, as Python does).
// DataLoss for truncated input, InvalidData for forbidden globals, malformed structure, cycles or
// exceeded limits; all messages start with "pickle byte N: ".
Result<Document> Unpickle(std::string_view data, const Limits& limits = {});

}  // namespace lastcot::pickle
