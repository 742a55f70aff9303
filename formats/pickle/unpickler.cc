#include "formats/pickle/unpickler.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <map>
#include <unordered_map>

namespace lastcot::pickle {
namespace {

// Opcodes, named as in CPython's Lib/pickle.py.
enum Op : uint8_t {
  kMark = '(',
  kStop = '.',
  kPop = '0',
  kPopMark = '1',
  kDup = '2',
  kFloat = 'F',
  kInt = 'I',
  kBinInt = 'J',
  kBinInt1 = 'K',
  kLong = 'L',
  kBinInt2 = 'M',
  kNone = 'N',
  kPersId = 'P',
  kBinPersId = 'Q',
  kReduce = 'R',
  kString = 'S',
  kBinString = 'T',
  kShortBinString = 'U',
  kUnicode = 'V',
  kBinUnicode = 'X',
  kAppend = 'a',
  kBuild = 'b',
  kGlobal = 'c',
  kDict = 'd',
  kEmptyDict = '}',
  kAppends = 'e',
  kGet = 'g',
  kBinGet = 'h',
  kInst = 'i',
  kLongBinGet = 'j',
  kList = 'l',
  kEmptyList = ']',
  kObj = 'o',
  kPut = 'p',
  kBinPut = 'q',
  kLongBinPut = 'r',
  kSetItem = 's',
  kTuple = 't',
  kEmptyTuple = ')',
  kSetItems = 'u',
  kBinFloat = 'G',
  kProto = 0x80,
  kNewObj = 0x81,
  kExt1 = 0x82,
  kExt2 = 0x83,
  kExt4 = 0x84,
  kTuple1 = 0x85,
  kTuple2 = 0x86,
  kTuple3 = 0x87,
  kNewTrue = 0x88,
  kNewFalse = 0x89,
  kLong1 = 0x8a,
  kLong4 = 0x8b,
  kBinBytes = 'B',
  kShortBinBytes = 'C',
  kShortBinUnicode = 0x8c,
  kBinUnicode8 = 0x8d,
  kBinBytes8 = 0x8e,
  kEmptySet = 0x8f,
  kAddItems = 0x90,
  kFrozenSet = 0x91,
  kNewObjEx = 0x92,
  kStackGlobal = 0x93,
  kMemoize = 0x94,
  kFrame = 0x95,
  kByteArray8 = 0x96,
  kNextBuffer = 0x97,
  kReadonlyBuffer = 0x98,
};

// What an allowlisted global means. Everything is interpreted here; nothing is looked up or run.
enum class Global {
  kReconstruct,
  kFromBuffer,
  kNdarrayClass,
  kDtypeClass,
  kScalar,
  kEncode,
  kBytes,
  kClass
};

// `name` is "module.name"; protocols 0-2 write Python 2 module names, mapped as Python 3 does.
const Global* LookupGlobal(std::string_view name) {
  std::string fixed;
  for (auto [py2, py3] :
       {std::pair<std::string_view, std::string_view>{"__builtin__.", "builtins."},
        {"copy_reg.", "copyreg."}}) {
    if (name.substr(0, py2.size()) == py2) {
      fixed = std::string(py3) + std::string(name.substr(py2.size()));
      name = fixed;
    }
  }
  static const std::map<std::string, Global, std::less<>> kAllowed = {
      {"numpy.core.multiarray._reconstruct", Global::kReconstruct},
      {"numpy._core.multiarray._reconstruct", Global::kReconstruct},
      // Protocol 5 pickles arrays as _frombuffer(bytearray, dtype, shape, order).
      {"numpy.core.numeric._frombuffer", Global::kFromBuffer},
      {"numpy._core.numeric._frombuffer", Global::kFromBuffer},
      {"numpy.ndarray", Global::kNdarrayClass},
      {"numpy.dtype", Global::kDtypeClass},
      {"numpy.core.multiarray.scalar", Global::kScalar},
      {"numpy._core.multiarray.scalar", Global::kScalar},
      // Protocols 0-2 spell a bytes object as _codecs.encode(latin1 text, 'latin1').
      {"_codecs.encode", Global::kEncode},
      // bytes() / bytearray(b"..."): how protocols 0-4 spell b"" and bytearrays (never
      // bytes(n), which would allocate n bytes).
      {"builtins.bytes", Global::kBytes},
      {"builtins.bytearray", Global::kBytes},
      {"rlbench.demo.Demo", Global::kClass},
      {"rlbench.backend.observation.Observation", Global::kClass},
  };
  auto it = kAllowed.find(name);
  return it == kAllowed.end() ? nullptr : &it->second;
}

uint64_t LoadUint(const char* p, int n, bool big_endian) {
  uint64_t v = 0;
  for (int i = 0; i < n; ++i) {
    const int k = big_endian ? i : n - 1 - i;
    v = (v << 8) | static_cast<uint8_t>(p[k]);
  }
  return v;
}

int64_t SignExtend(uint64_t v, int bytes) {
  if (bytes >= 8) return static_cast<int64_t>(v);
  const int shift = 64 - 8 * bytes;
  return static_cast<int64_t>(v << shift) >> shift;
}

double HalfToDouble(uint16_t h) {
  const int exp = (h >> 10) & 0x1f;
  const int mant = h & 0x3ff;
  double v;
  if (exp == 0) {
    v = std::ldexp(mant, -24);
  } else if (exp == 31) {
    v = mant ? std::numeric_limits<double>::quiet_NaN() : std::numeric_limits<double>::infinity();
  } else {
    v = std::ldexp(mant + 1024, exp - 25);
  }
  return (h & 0x8000) ? -v : v;
}

// One element of a b/i/u/f dtype as a double; false for other dtypes.
bool ElementToDouble(const Dtype& dt, const char* p, double* out) {
  const int n = static_cast<int>(dt.itemsize);
  if (n > 8 || std::strchr("biuf", dt.kind) == nullptr) return false;
  const uint64_t bits = LoadUint(p, n, dt.byte_order == '>');
  switch (dt.kind) {
    case 'b':
      *out = bits != 0 ? 1.0 : 0.0;
      return n == 1;
    case 'i':
      *out = static_cast<double>(SignExtend(bits, n));
      return n == 1 || n == 2 || n == 4 || n == 8;
    case 'u':
      *out = static_cast<double>(bits);
      return n == 1 || n == 2 || n == 4 || n == 8;
    case 'f':
      if (n == 2) {
        *out = HalfToDouble(static_cast<uint16_t>(bits));
        return true;
      }
      if (n == 4) {
        float f;
        const uint32_t b32 = static_cast<uint32_t>(bits);
        std::memcpy(&f, &b32, 4);
        *out = f;
        return true;
      }
      if (n == 8) {
        std::memcpy(out, &bits, 8);
        return true;
      }
      return false;
    default:
      return false;
  }
}

void AppendUtf8(uint32_t cp, std::string* out) {
  if (cp < 0x80) {
    out->push_back(static_cast<char>(cp));
  } else if (cp < 0x800) {
    out->push_back(static_cast<char>(0xc0 | (cp >> 6)));
    out->push_back(static_cast<char>(0x80 | (cp & 0x3f)));
  } else if (cp < 0x10000) {
    out->push_back(static_cast<char>(0xe0 | (cp >> 12)));
    out->push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3f)));
    out->push_back(static_cast<char>(0x80 | (cp & 0x3f)));
  } else {
    out->push_back(static_cast<char>(0xf0 | (cp >> 18)));
    out->push_back(static_cast<char>(0x80 | ((cp >> 12) & 0x3f)));
    out->push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3f)));
    out->push_back(static_cast<char>(0x80 | (cp & 0x3f)));
  }
}

std::string Latin1ToUtf8(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (char c : s) AppendUtf8(static_cast<uint8_t>(c), &out);
  return out;
}

// The inverse, for text that stands for bytes (py2 str, _codecs.encode(..., 'latin1')).
bool Utf8ToLatin1(std::string_view s, std::string* out) {
  out->clear();
  out->reserve(s.size());
  for (size_t i = 0; i < s.size(); ++i) {
    const uint8_t c = static_cast<uint8_t>(s[i]);
    if (c < 0x80) {
      out->push_back(static_cast<char>(c));
    } else if ((c == 0xc2 || c == 0xc3) && i + 1 < s.size() &&
               (static_cast<uint8_t>(s[i + 1]) & 0xc0) == 0x80) {
      out->push_back(
          static_cast<char>(((c & 0x03) << 6) | (static_cast<uint8_t>(s[i + 1]) & 0x3f)));
      ++i;
    } else {
      return false;
    }
  }
  return true;
}

int HexDigit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// Python's 'raw-unicode-escape' (protocol 0 UNICODE): bytes are latin1 code points except the
// escapes \uXXXX and \UXXXXXXXX.
bool DecodeRawUnicodeEscape(std::string_view s, std::string* out) {
  for (size_t i = 0; i < s.size(); ++i) {
    const size_t digits = (s[i] == '\\' && i + 1 < s.size()) ? (s[i + 1] == 'u'   ? 4
                                                                : s[i + 1] == 'U' ? 8
                                                                                  : 0)
                                                             : 0;
    if (digits == 0) {
      AppendUtf8(static_cast<uint8_t>(s[i]), out);
      continue;
    }
    if (i + 2 + digits > s.size()) return false;
    uint32_t cp = 0;
    for (size_t k = 0; k < digits; ++k) {
      const int d = HexDigit(s[i + 2 + k]);
      if (d < 0) return false;
      cp = cp * 16 + d;
    }
    if (cp > 0x10ffff) return false;
    AppendUtf8(cp, out);
    i += 1 + digits;
  }
  return true;
}

std::string_view Trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

bool ParseInt(std::string_view s, int64_t* out) {
  s = Trim(s);
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), *out);
  return ec == std::errc() && p == s.data() + s.size() && !s.empty();
}

// Children of a node in a fixed order (for the final graph check).
size_t ChildCount(const Value& v) {
  return v.items.size() + 2 * v.entries.size() + (v.args ? 1 : 0) + (v.state ? 1 : 0) +
         (v.array ? v.array->objects.size() : 0);
}
const Value* ChildAt(const Value& v, size_t i) {
  if (i < v.items.size()) return v.items[i];
  i -= v.items.size();
  if (i < 2 * v.entries.size()) return i % 2 ? v.entries[i / 2].second : v.entries[i / 2].first;
  i -= 2 * v.entries.size();
  if (v.args && i-- == 0) return v.args;
  if (v.state && i-- == 0) return v.state;
  return v.array->objects[i];
}

}  // namespace

const char* KindName(Kind kind) {
  switch (kind) {
    case Kind::kNone:
      return "None";
    case Kind::kBool:
      return "bool";
    case Kind::kInt:
      return "int";
    case Kind::kFloat:
      return "float";
    case Kind::kString:
      return "str";
    case Kind::kBytes:
      return "bytes";
    case Kind::kList:
      return "list";
    case Kind::kTuple:
      return "tuple";
    case Kind::kSet:
      return "set";
    case Kind::kDict:
      return "dict";
    case Kind::kObject:
      return "object";
    case Kind::kNdArray:
      return "ndarray";
    case Kind::kDtype:
      return "dtype";
    case Kind::kGlobal:
      return "global";
  }
  return "?";
}

std::string Dtype::str() const {
  std::string s{byte_order, kind};
  if (kind == 'O') return s;
  return s + std::to_string(kind == 'U' ? itemsize / 4 : itemsize);
}

int64_t NdArray::size() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;  // overflow excluded when the array was decoded
  return n;
}

Result<std::vector<double>> NdArray::ToDoubles() const {
  const int64_t n = size();
  std::vector<double> out(n);
  for (int64_t i = 0; i < n; ++i) {
    if (!ElementToDouble(dtype, data.data() + i * dtype.itemsize, &out[i])) {
      return InvalidData("array of dtype " + dtype.str() + " cannot be read as numbers");
    }
  }
  return out;
}

const Value* Value::Find(std::string_view key) const {
  if (kind == Kind::kObject) return state ? state->Find(key) : nullptr;
  if (kind != Kind::kDict) return nullptr;
  for (auto it = entries.rbegin(); it != entries.rend(); ++it) {
    if (it->first->kind == Kind::kString && it->first->text == key) return it->second;
  }
  return nullptr;
}

double Value::AsDouble() const {
  switch (kind) {
    case Kind::kBool:
      return boolean ? 1.0 : 0.0;
    case Kind::kInt:
      return static_cast<double>(integer);
    case Kind::kFloat:
      return number;
    default:
      return 0.0;
  }
}

class Unpickler {
 public:
  Unpickler(std::string_view in, const Limits& limits)
      : in_(in),
        limits_(limits),
        expansion_budget_(limits.expansion_factor * static_cast<int64_t>(in.size()) +
                          limits.expansion_slack) {}

  Result<Document> Run() {
    LASTCOT_ASSIGN_OR_RETURN(none_, New(Kind::kNone));
    LASTCOT_ASSIGN_OR_RETURN(true_, New(Kind::kBool));
    true_->boolean = true;
    LASTCOT_ASSIGN_OR_RETURN(false_, New(Kind::kBool));
    while (true) {
      op_pos_ = pos_;
      if (pos_ >= in_.size()) return Error(StatusCode::kDataLoss, "input ends before STOP");
      const uint8_t op = static_cast<uint8_t>(in_[pos_++]);
      if (op == kStop) break;
      LASTCOT_RETURN_IF_ERROR(Step(op));
    }
    LASTCOT_ASSIGN_OR_RETURN(Value * root, Pop());
    LASTCOT_RETURN_IF_ERROR(CheckGraph(root));
    doc_.root_ = root;
    return std::move(doc_);
  }

 private:
  Status Error(StatusCode code, const std::string& message) const {
    return Status(code, "pickle byte " + std::to_string(op_pos_) + ": " + message);
  }
  Status Bad(const std::string& message) const { return Error(StatusCode::kInvalidData, message); }

  // ---- input ----
  Result<std::string_view> Take(uint64_t n, const char* what) {
    const uint64_t left = in_.size() - pos_;
    if (n > left) {
      return Error(StatusCode::kDataLoss, std::string(what) + " needs " + std::to_string(n) +
                                              " bytes but only " + std::to_string(left) +
                                              " are left");
    }
    std::string_view s = in_.substr(pos_, n);
    pos_ += n;
    return s;
  }
  Result<uint64_t> ReadUint(int bytes, const char* what) {
    LASTCOT_ASSIGN_OR_RETURN(std::string_view s, Take(bytes, what));
    return LoadUint(s.data(), bytes, false);
  }
  Result<std::string_view> ReadLine(const char* what) {
    const size_t nl = in_.find('\n', pos_);
    if (nl == std::string_view::npos) {
      return Error(StatusCode::kDataLoss, std::string(what) + ": no end of line before the end");
    }
    std::string_view s = in_.substr(pos_, nl - pos_);
    pos_ = nl + 1;
    return s;
  }
  // A length-prefixed payload: `len_bytes` little-endian length then the bytes.
  Result<std::string_view> ReadCounted(int len_bytes, bool is_signed, const char* what) {
    LASTCOT_ASSIGN_OR_RETURN(uint64_t n, ReadUint(len_bytes, what));
    if (is_signed && SignExtend(n, len_bytes) < 0)
      return Bad(std::string(what) + ": negative length");
    return Take(n, what);
  }
  Status Charge(uint64_t bytes) {
    if (static_cast<int64_t>(bytes) > expansion_budget_) {
      return Bad("pickle expands beyond the limit of " + std::to_string(limits_.expansion_factor) +
                 "x its size");
    }
    expansion_budget_ -= static_cast<int64_t>(bytes);
    return Status::Ok();
  }

  // ---- nodes and stack ----
  Result<Value*> New(Kind kind) {
    if (static_cast<int64_t>(doc_.nodes_.size()) >= limits_.max_nodes) {
      return Bad("more than " + std::to_string(limits_.max_nodes) + " values");
    }
    doc_.nodes_.push_back(std::make_unique<Value>());
    doc_.nodes_.back()->kind = kind;
    return doc_.nodes_.back().get();
  }
  Result<Value*> PushNew(Kind kind) {
    LASTCOT_ASSIGN_OR_RETURN(Value * v, New(kind));
    LASTCOT_RETURN_IF_ERROR(Push(v));
    return v;
  }
  Status Push(Value* v) {
    if (static_cast<int64_t>(stack_.size()) >= limits_.max_stack) {
      return Bad("more than " + std::to_string(limits_.max_stack) + " values on the stack");
    }
    stack_.push_back(v);
    return Status::Ok();
  }
  // Items below the innermost MARK belong to an outer frame (Python keeps them in a separate
  // list), so popping into them is an underflow.
  size_t FrameBase() const { return marks_.empty() ? 0 : marks_.back(); }
  Result<Value*> Top() {
    if (stack_.size() <= FrameBase()) return Bad("stack underflow");
    return stack_.back();
  }
  Result<Value*> Pop() {
    LASTCOT_ASSIGN_OR_RETURN(Value * v, Top());
    stack_.pop_back();
    return v;
  }
  Result<Value*> PopKind(Kind kind, const char* what) {
    LASTCOT_ASSIGN_OR_RETURN(Value * v, Pop());
    if (v->kind != kind) {
      return Bad(std::string(what) + " must be a " + KindName(kind) + ", got a " +
                 KindName(v->kind));
    }
    return v;
  }
  Result<Value*> TopKind(Kind kind, const char* op) {
    LASTCOT_ASSIGN_OR_RETURN(Value * v, Top());
    if (v->kind != kind) return Bad(std::string(op) + " on a " + KindName(v->kind));
    return v;
  }
  Result<std::vector<const Value*>> PopMark() {
    if (marks_.empty()) return Bad("no MARK on the stack");
    std::vector<const Value*> items(stack_.begin() + marks_.back(), stack_.end());
    stack_.resize(marks_.back());
    marks_.pop_back();
    return items;
  }
  Status PushInt(int64_t v) {
    LASTCOT_ASSIGN_OR_RETURN(Value * n, PushNew(Kind::kInt));
    n->integer = v;
    return Status::Ok();
  }
  Status PushText(Kind kind, std::string text) {
    LASTCOT_ASSIGN_OR_RETURN(Value * n, PushNew(kind));
    n->text = std::move(text);
    return Status::Ok();
  }
  Status PushSequence(Kind kind, std::vector<const Value*> items) {
    LASTCOT_ASSIGN_OR_RETURN(Value * n, PushNew(kind));
    n->items = std::move(items);
    return Status::Ok();
  }
  Status PushTupleOf(int n) {
    if (stack_.size() < FrameBase() + n) return Bad("stack underflow");
    std::vector<const Value*> items(stack_.end() - n, stack_.end());
    stack_.resize(stack_.size() - n);
    return PushSequence(Kind::kTuple, std::move(items));
  }
  Status AddPairs(Value* dict, const std::vector<const Value*>& kv) {
    if (kv.size() % 2) return Bad("odd number of items for a dict");
    for (size_t i = 0; i < kv.size(); i += 2) dict->entries.emplace_back(kv[i], kv[i + 1]);
    return Status::Ok();
  }

  // ---- memo ----
  Status MemoPut(uint64_t index) {
    LASTCOT_ASSIGN_OR_RETURN(Value * v, Top());
    if (memo_.find(index) == memo_.end() &&
        static_cast<int64_t>(memo_.size()) >= limits_.max_memo_entries) {
      return Bad("more than " + std::to_string(limits_.max_memo_entries) + " memo entries");
    }
    memo_[index] = v;
    return Status::Ok();
  }
  Status MemoGet(uint64_t index) {
    auto it = memo_.find(index);
    if (it == memo_.end()) return Bad("memo key " + std::to_string(index) + " is not set");
    return Push(it->second);
  }
  Result<uint64_t> LineIndex(const char* what) {
    LASTCOT_ASSIGN_OR_RETURN(std::string_view line, ReadLine(what));
    int64_t i;
    if (!ParseInt(line, &i) || i < 0) return Bad(std::string(what) + ": bad index");
    return static_cast<uint64_t>(i);
  }

  // ---- numbers ----
  Status PushLong(std::string_view bytes) {
    // Little-endian two's complement of any length; must fit int64.
    const size_t n = bytes.size();
    if (n == 0) return PushInt(0);
    const bool negative = static_cast<uint8_t>(bytes[n - 1]) & 0x80;
    for (size_t i = 8; i < n; ++i) {
      if (static_cast<uint8_t>(bytes[i]) != (negative ? 0xff : 0x00)) {
        return Bad("integer does not fit in 64 bits");
      }
    }
    const int k = static_cast<int>(std::min<size_t>(n, 8));
    const int64_t v = SignExtend(LoadUint(bytes.data(), k, false), k);
    if (n > 8 && (v < 0) != negative) return Bad("integer does not fit in 64 bits");
    return PushInt(v);
  }
  Status PushTextInt(std::string_view line, bool is_long) {
    line = Trim(line);
    if (is_long && !line.empty() && line.back() == 'L') line.remove_suffix(1);
    if (!is_long && (line == "00" || line == "01")) return Push(line == "01" ? true_ : false_);
    int64_t v;
    if (!ParseInt(line, &v)) {
      return Bad("bad integer '" + std::string(line.substr(0, 40)) + "' (or beyond 64 bits)");
    }
    return PushInt(v);
  }
  Status PushFloat(double d) {
    LASTCOT_ASSIGN_OR_RETURN(Value * n, PushNew(Kind::kFloat));
    n->number = d;
    return Status::Ok();
  }
  Status PushTextFloat(std::string_view line) {
    std::string_view s = Trim(line);
    if (!s.empty() && s.front() == '+') s.remove_prefix(1);
    double d;
    auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), d);
    if (s.empty() || ec != std::errc() || p != s.data() + s.size()) {
      return Bad("bad float '" + std::string(s.substr(0, 40)) + "'");
    }
    return PushFloat(d);
  }

  // ---- globals and calls ----
  Status PushGlobal(std::string_view module, std::string_view name) {
    std::string full = std::string(module) + "." + std::string(name);
    if (LookupGlobal(full) == nullptr) {
      // Quote at most 200 bytes so a garbage "name" cannot flood the message.
      return Bad("forbidden pickle global '" + full.substr(0, 200) + "'");
    }
    return PushText(Kind::kGlobal, std::move(full));
  }

  Result<Value*> NewObject(const Value* cls, const Value* args) {
    if (*LookupGlobal(cls->text) != Global::kClass) {
      return Bad("'" + cls->text + "' cannot be instantiated");
    }
    LASTCOT_ASSIGN_OR_RETURN(Value * obj, New(Kind::kObject));
    obj->text = cls->text;
    obj->args = args;
    return obj;
  }

  static const Value* Arg(const Value* args, size_t i) {
    return i < args->items.size() ? args->items[i] : nullptr;
  }

  Result<Value*> Call(const Value* fn, const Value* args) {
    const size_t n = args->items.size();
    switch (*LookupGlobal(fn->text)) {
      case Global::kClass:
        return NewObject(fn, args);
      case Global::kNdarrayClass:
        return Bad("numpy.ndarray called directly");
      case Global::kReconstruct: {
        // _reconstruct(ndarray, (0,), b'b') makes an empty int8 array that BUILD then fills.
        if (n != 3 || Arg(args, 0)->kind != Kind::kGlobal ||
            *LookupGlobal(Arg(args, 0)->text) != Global::kNdarrayClass) {
          return Bad("_reconstruct expects (numpy.ndarray, shape, typecode)");
        }
        LASTCOT_ASSIGN_OR_RETURN(Value * v, New(Kind::kNdArray));
        v->array = std::make_unique<NdArray>();
        v->array->dtype = Dtype{'|', 'i', 1};
        v->array->shape = {0};
        return v;
      }
      case Global::kDtypeClass: {
        if (n < 1 || Arg(args, 0)->kind != Kind::kString)
          return Bad("numpy.dtype expects a type string");
        LASTCOT_ASSIGN_OR_RETURN(Value * v, New(Kind::kDtype));
        LASTCOT_ASSIGN_OR_RETURN(v->dtype, ParseTypestr(Arg(args, 0)->text));
        return v;
      }
      case Global::kScalar:
        return MakeScalar(args);
      case Global::kFromBuffer: {
        if (n != 4 || Arg(args, 0)->kind != Kind::kBytes || Arg(args, 1)->kind != Kind::kDtype ||
            Arg(args, 3)->kind != Kind::kString) {
          return Bad("_frombuffer expects (buffer, dtype, shape, order)");
        }
        const std::string& order = Arg(args, 3)->text;
        if (order != "C" && order != "F") return Bad("_frombuffer order must be 'C' or 'F'");
        LASTCOT_ASSIGN_OR_RETURN(Value * v, New(Kind::kNdArray));
        v->array = std::make_unique<NdArray>();
        LASTCOT_RETURN_IF_ERROR(FillArray(v->array.get(), Arg(args, 1)->dtype, Arg(args, 2),
                                          order == "F", Arg(args, 0)));
        return v;
      }
      case Global::kBytes:
        if (n == 0) return New(Kind::kBytes);
        if (n == 1 && Arg(args, 0)->kind == Kind::kBytes) return const_cast<Value*>(Arg(args, 0));
        [[fallthrough]];  // bytearray(str, encoding)
      case Global::kEncode: {
        if (n != 2 || Arg(args, 0)->kind != Kind::kString || Arg(args, 1)->kind != Kind::kString) {
          return Bad("'" + fn->text + "' expects (str, encoding)");
        }
        std::string enc = Arg(args, 1)->text;
        for (char& c : enc) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
        LASTCOT_ASSIGN_OR_RETURN(Value * v, New(Kind::kBytes));
        if (enc == "utf-8" || enc == "utf8") {
          v->text = Arg(args, 0)->text;
        } else if (enc == "latin1" || enc == "latin-1" || enc == "iso-8859-1") {
          if (!Utf8ToLatin1(Arg(args, 0)->text, &v->text)) {
            return Bad("'" + fn->text + "': text is not latin1");
          }
        } else {
          return Bad("'" + fn->text + "': unsupported encoding '" + enc.substr(0, 40) + "'");
        }
        LASTCOT_RETURN_IF_ERROR(Charge(v->text.size()));
        return v;
      }
    }
    return Bad("unhandled global");
  }

  // numpy type strings as numpy.dtype's pickle gives them: "f8", "u1", "b1", "O8", "U5", "S3".
  Result<Dtype> ParseTypestr(std::string_view s) {
    const std::string quoted = "'" + std::string(s.substr(0, 40)) + "'";
    Dtype dt;
    if (!s.empty() && (s[0] == '<' || s[0] == '>' || s[0] == '|' || s[0] == '=')) {
      dt.byte_order = s[0] == '=' ? '<' : s[0];
      s.remove_prefix(1);
    } else {
      dt.byte_order = '<';
    }
    if (s.empty()) return Bad("empty numpy type string");
    dt.kind = s[0] == 'a' ? 'S' : s[0];
    s.remove_prefix(1);
    int64_t count = 0;
    if (!s.empty() && (!ParseInt(s, &count) || count < 0 || count > (1 << 24))) {
      return Bad("unsupported numpy dtype " + quoted);
    }
    auto valid = [&](std::initializer_list<int64_t> sizes) {
      for (int64_t v : sizes) {
        if (count == v) return true;
      }
      return false;
    };
    switch (dt.kind) {
      case 'b':
        if (!valid({1})) return Bad("unsupported numpy dtype " + quoted);
        break;
      case 'i':
      case 'u':
        if (!valid({1, 2, 4, 8})) return Bad("unsupported numpy dtype " + quoted);
        break;
      case 'f':
        if (!valid({2, 4, 8, 12, 16})) return Bad("unsupported numpy dtype " + quoted);
        break;
      case 'c':
        if (!valid({8, 16, 24, 32})) return Bad("unsupported numpy dtype " + quoted);
        break;
      case 'O':
        count = 8;
        break;
      case 'S':
      case 'V':
        break;
      case 'U':
        count *= 4;
        break;
      default:
        return Bad("unsupported numpy dtype " + quoted);
    }
    dt.itemsize = count;
    NormaliseByteOrder(&dt);
    return dt;
  }
  static void NormaliseByteOrder(Dtype* dt) {
    if (dt->kind == 'b' || dt->kind == 'O' || dt->kind == 'S' || dt->kind == 'V' ||
        (dt->itemsize == 1 && dt->kind != 'U')) {
      dt->byte_order = '|';
    } else if (dt->byte_order != '>') {
      dt->byte_order = '<';
    }
  }

  // numpy.dtype.__setstate__: (version, byte order, subarray, names, fields, elsize, alignment,
  // flags[, metadata]).
  Status BuildDtype(Value* target, const Value* state) {
    if (state->kind != Kind::kTuple || state->items.size() < 2 ||
        state->items[0]->kind != Kind::kInt || state->items[1]->kind != Kind::kString ||
        state->items[1]->text.size() != 1) {
      return Bad("bad numpy dtype state");
    }
    const auto& st = state->items;
    if (st[0]->integer >= 3 && st.size() >= 6) {
      for (int i = 2; i <= 4; ++i) {
        if (st[i]->kind != Kind::kNone)
          return Bad("structured or sub-array numpy dtypes are not supported");
      }
      // Flexible dtypes (strings, void) carry their real itemsize here.
      const bool flexible = std::strchr("SUV", target->dtype.kind) != nullptr;
      if (flexible && st[5]->kind == Kind::kInt && st[5]->integer >= 0) {
        if (st[5]->integer > (int64_t{1} << 30)) return Bad("numpy dtype itemsize too large");
        target->dtype.itemsize = st[5]->integer;
      }
    }
    const char order = st[1]->text[0];
    target->dtype.byte_order = order == '>' ? '>' : '<';
    NormaliseByteOrder(&target->dtype);
    return Status::Ok();
  }

  // numpy.ndarray.__setstate__: ([version,] shape, dtype, is_fortran, data).
  Status BuildArray(Value* target, const Value* state) {
    if (state->kind != Kind::kTuple || (state->items.size() != 4 && state->items.size() != 5)) {
      return Bad("bad numpy array state");
    }
    const size_t o = state->items.size() - 4;
    const Value* dtype = state->items[o + 1];
    const Value* fortran = state->items[o + 2];
    if (dtype->kind != Kind::kDtype || !fortran->is_number()) return Bad("bad numpy array state");
    NdArray fresh;
    LASTCOT_RETURN_IF_ERROR(FillArray(&fresh, dtype->dtype, state->items[o],
                                      fortran->AsDouble() != 0, state->items[o + 3]));
    *target->array = std::move(fresh);
    return Status::Ok();
  }

  Status FillArray(NdArray* a, const Dtype& dtype, const Value* shape, bool fortran,
                   const Value* data) {
    if (shape->kind != Kind::kTuple && shape->kind != Kind::kList)
      return Bad("array shape is not a tuple");
    if (shape->items.size() > 64) return Bad("array has more than 64 dimensions");
    int64_t count = 1;
    for (const Value* d : shape->items) {
      if (d->kind != Kind::kInt || d->integer < 0) return Bad("bad array dimension");
      if (d->integer != 0 && count > std::numeric_limits<int64_t>::max() / d->integer) {
        return Bad("array too large");
      }
      count *= d->integer;
      a->shape.push_back(d->integer);
    }
    a->dtype = dtype;
    if (dtype.kind == 'O') {
      if (data->kind != Kind::kList || static_cast<int64_t>(data->items.size()) != count) {
        return Bad("object array data must be a list of " + std::to_string(count) + " items");
      }
      // numpy lists object elements in C order even for Fortran-order arrays (_getlist_pkl
      // walks a C-order iterator), so the flag does not apply here.
      a->objects = data->items;
      return Status::Ok();
    }
    std::string latin1;
    std::string_view raw = data->text;
    if (data->kind == Kind::kString) {  // py2 str, loaded as latin1 text
      if (!Utf8ToLatin1(data->text, &latin1)) return Bad("array data text is not latin1");
      raw = latin1;
    } else if (data->kind != Kind::kBytes) {
      return Bad(std::string("array data is a ") + KindName(data->kind));
    }
    const int64_t item = dtype.itemsize;
    const int64_t have = static_cast<int64_t>(raw.size());
    const bool fits = item == 0 ? have == 0 : count <= have / item && count * item == have;
    if (!fits) {
      return Bad("array of " + std::to_string(count) + " x " + dtype.str() +
                 " does not match its " + std::to_string(have) + " data bytes");
    }
    LASTCOT_RETURN_IF_ERROR(Charge(raw.size()));
    if (!fortran || a->shape.size() < 2) {
      a->data.assign(raw);
    } else {
      a->data.resize(raw.size());
      FortranToC(a->shape, [&](int64_t c, int64_t f) {
        std::memcpy(&a->data[c * item], raw.data() + f * item, item);
      });
    }
    if (a->dtype.byte_order == '>') {
      const int64_t unit = dtype.kind == 'c' ? item / 2 : dtype.kind == 'U' ? 4 : item;
      for (int64_t p = 0; unit > 1 && p + unit <= static_cast<int64_t>(a->data.size()); p += unit) {
        std::reverse(a->data.begin() + p, a->data.begin() + p + unit);
      }
      a->dtype.byte_order = '<';
    }
    return Status::Ok();
  }

  // Calls fn(c_index, f_index) for every element in C order, f_index being where that element
  // sits in Fortran order.
  template <typename Fn>
  static void FortranToC(const std::vector<int64_t>& shape, Fn fn) {
    int64_t count = 1;
    for (int64_t d : shape) count *= d;
    if (count == 0) return;
    const size_t nd = shape.size();
    std::vector<int64_t> fstride(nd, 1), idx(nd, 0);
    for (size_t k = 1; k < nd; ++k) fstride[k] = fstride[k - 1] * shape[k - 1];
    int64_t f = 0;
    for (int64_t c = 0; c < count; ++c) {
      fn(c, f);
      for (size_t k = nd; k-- > 0;) {  // odometer, last axis fastest
        if (++idx[k] < shape[k]) {
          f += fstride[k];
          break;
        }
        f -= (shape[k] - 1) * fstride[k];
        idx[k] = 0;
      }
    }
  }

  // numpy.core.multiarray.scalar(dtype, bytes): the value of a numpy scalar.
  Result<Value*> MakeScalar(const Value* args) {
    if (args->items.size() != 2 || Arg(args, 0)->kind != Kind::kDtype) {
      return Bad("scalar expects (dtype, data)");
    }
    const Dtype& dt = Arg(args, 0)->dtype;
    const Value* data = Arg(args, 1);
    if (dt.kind == 'O') return const_cast<Value*>(data);  // an object scalar is the object
    std::string latin1;
    std::string_view raw = data->text;
    if (data->kind == Kind::kString) {
      if (!Utf8ToLatin1(data->text, &latin1)) return Bad("scalar data text is not latin1");
      raw = latin1;
    } else if (data->kind != Kind::kBytes) {
      return Bad("scalar data is not bytes");
    }
    if (static_cast<int64_t>(raw.size()) != dt.itemsize) {
      return Bad("scalar " + dt.str() + " has " + std::to_string(raw.size()) + " data bytes");
    }
    const bool big = dt.byte_order == '>';
    const int n = static_cast<int>(dt.itemsize);
    Value* v = nullptr;
    if (dt.kind == 'b') {
      v = raw[0] ? true_ : false_;
    } else if (dt.kind == 'i' && n <= 8) {
      LASTCOT_ASSIGN_OR_RETURN(v, New(Kind::kInt));
      v->integer = SignExtend(LoadUint(raw.data(), n, big), n);
    } else if (dt.kind == 'u' && n <= 8) {
      const uint64_t u = LoadUint(raw.data(), n, big);
      if (u > static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) {
        return Bad("uint64 scalar beyond int64");
      }
      LASTCOT_ASSIGN_OR_RETURN(v, New(Kind::kInt));
      v->integer = static_cast<int64_t>(u);
    } else if (double d; dt.kind == 'f' && ElementToDouble(dt, raw.data(), &d)) {
      LASTCOT_ASSIGN_OR_RETURN(v, New(Kind::kFloat));
      v->number = d;
    } else {  // complex, strings, long double: keep as a 0-d array
      LASTCOT_ASSIGN_OR_RETURN(v, New(Kind::kNdArray));
      v->array = std::make_unique<NdArray>();
      LASTCOT_ASSIGN_OR_RETURN(Value * bytes, New(Kind::kBytes));
      bytes->text.assign(raw);
      LASTCOT_ASSIGN_OR_RETURN(Value * shape, New(Kind::kTuple));
      LASTCOT_RETURN_IF_ERROR(FillArray(v->array.get(), dt, shape, false, bytes));
    }
    return v;
  }

  Status Build() {
    LASTCOT_ASSIGN_OR_RETURN(Value * state, Pop());
    LASTCOT_ASSIGN_OR_RETURN(Value * target, Top());
    switch (target->kind) {
      case Kind::kObject:
        if (target->state != nullptr) return Bad("object state set twice");
        target->state = state;
        return Status::Ok();
      case Kind::kNdArray:
        return BuildArray(target, state);
      case Kind::kDtype:
        return BuildDtype(target, state);
      default:
        return Bad(std::string("BUILD on a ") + KindName(target->kind));
    }
  }

  Status Step(uint8_t op) {
    switch (op) {
      case kProto: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t proto, ReadUint(1, "PROTO"));
        if (proto > 5) return Bad("unsupported pickle protocol " + std::to_string(proto));
        return Status::Ok();
      }
      case kFrame: {  // only a read-ahead hint: opcodes are parsed the same either way
        LASTCOT_ASSIGN_OR_RETURN(uint64_t n, ReadUint(8, "FRAME"));
        if (n > in_.size() - pos_) {
          return Error(StatusCode::kDataLoss,
                       "FRAME of " + std::to_string(n) + " bytes exceeds the input");
        }
        return Status::Ok();
      }
      case kMark:
        if (static_cast<int64_t>(marks_.size()) >= limits_.max_marks) {
          return Bad("more than " + std::to_string(limits_.max_marks) + " nested MARKs");
        }
        marks_.push_back(stack_.size());
        return Status::Ok();
      case kPop:
        if (stack_.size() > FrameBase()) {
          stack_.pop_back();
        } else if (!marks_.empty()) {
          marks_.pop_back();
        } else {
          return Bad("stack underflow");
        }
        return Status::Ok();
      case kPopMark:
        return PopMark().status();
      case kDup: {
        LASTCOT_ASSIGN_OR_RETURN(Value * v, Top());
        return Push(v);
      }
      case kNone:
        return Push(none_);
      case kNewTrue:
        return Push(true_);
      case kNewFalse:
        return Push(false_);
      case kInt: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view line, ReadLine("INT"));
        return PushTextInt(line, false);
      }
      case kLong: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view line, ReadLine("LONG"));
        return PushTextInt(line, true);
      }
      case kBinInt: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t v, ReadUint(4, "BININT"));
        return PushInt(SignExtend(v, 4));
      }
      case kBinInt1: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t v, ReadUint(1, "BININT1"));
        return PushInt(static_cast<int64_t>(v));
      }
      case kBinInt2: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t v, ReadUint(2, "BININT2"));
        return PushInt(static_cast<int64_t>(v));
      }
      case kLong1: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view b, ReadCounted(1, false, "LONG1"));
        return PushLong(b);
      }
      case kLong4: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view b, ReadCounted(4, true, "LONG4"));
        return PushLong(b);
      }
      case kFloat: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view line, ReadLine("FLOAT"));
        return PushTextFloat(line);
      }
      case kBinFloat: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view b, Take(8, "BINFLOAT"));
        const uint64_t bits = LoadUint(b.data(), 8, true);
        double d;
        std::memcpy(&d, &bits, 8);
        return PushFloat(d);
      }
      case kBinUnicode: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s, ReadCounted(4, false, "BINUNICODE"));
        return PushText(Kind::kString, std::string(s));
      }
      case kShortBinUnicode: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s, ReadCounted(1, false, "SHORT_BINUNICODE"));
        return PushText(Kind::kString, std::string(s));
      }
      case kBinUnicode8: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s, ReadCounted(8, false, "BINUNICODE8"));
        return PushText(Kind::kString, std::string(s));
      }
      case kUnicode: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view line, ReadLine("UNICODE"));
        std::string text;
        if (!DecodeRawUnicodeEscape(line, &text)) return Bad("bad escape in UNICODE");
        LASTCOT_RETURN_IF_ERROR(Charge(text.size()));
        return PushText(Kind::kString, std::move(text));
      }
      case kBinString:
      case kShortBinString: {  // py2 str, decoded as latin1 like encoding='latin1'
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s,
                                 op == kBinString ? ReadCounted(4, true, "BINSTRING")
                                                  : ReadCounted(1, false, "SHORT_BINSTRING"));
        std::string text = Latin1ToUtf8(s);
        LASTCOT_RETURN_IF_ERROR(Charge(text.size()));
        return PushText(Kind::kString, std::move(text));
      }
      case kBinBytes: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s, ReadCounted(4, false, "BINBYTES"));
        return PushText(Kind::kBytes, std::string(s));
      }
      case kShortBinBytes: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s, ReadCounted(1, false, "SHORT_BINBYTES"));
        return PushText(Kind::kBytes, std::string(s));
      }
      case kBinBytes8:
      case kByteArray8: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view s, ReadCounted(8, false, "BINBYTES8"));
        return PushText(Kind::kBytes, std::string(s));
      }
      case kNextBuffer:
        return Bad("out-of-band buffers (NEXT_BUFFER) are not supported");
      case kReadonlyBuffer:
        return Top().status();  // a flag we do not keep
      case kEmptyTuple:
        return PushNew(Kind::kTuple).status();
      case kTuple1:
        return PushTupleOf(1);
      case kTuple2:
        return PushTupleOf(2);
      case kTuple3:
        return PushTupleOf(3);
      case kTuple: {
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        return PushSequence(Kind::kTuple, std::move(items));
      }
      case kEmptyList:
        return PushNew(Kind::kList).status();
      case kList: {
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        return PushSequence(Kind::kList, std::move(items));
      }
      case kAppend: {
        LASTCOT_ASSIGN_OR_RETURN(Value * v, Pop());
        LASTCOT_ASSIGN_OR_RETURN(Value * list, TopKind(Kind::kList, "APPEND"));
        list->items.push_back(v);
        return Status::Ok();
      }
      case kAppends: {
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        LASTCOT_ASSIGN_OR_RETURN(Value * list, TopKind(Kind::kList, "APPENDS"));
        list->items.insert(list->items.end(), items.begin(), items.end());
        return Status::Ok();
      }
      case kEmptyDict:
        return PushNew(Kind::kDict).status();
      case kDict: {
        LASTCOT_ASSIGN_OR_RETURN(auto kv, PopMark());
        LASTCOT_ASSIGN_OR_RETURN(Value * dict, PushNew(Kind::kDict));
        return AddPairs(dict, kv);
      }
      case kSetItem: {
        LASTCOT_ASSIGN_OR_RETURN(Value * v, Pop());
        LASTCOT_ASSIGN_OR_RETURN(Value * k, Pop());
        LASTCOT_ASSIGN_OR_RETURN(Value * dict, TopKind(Kind::kDict, "SETITEM"));
        dict->entries.emplace_back(k, v);
        return Status::Ok();
      }
      case kSetItems: {
        LASTCOT_ASSIGN_OR_RETURN(auto kv, PopMark());
        LASTCOT_ASSIGN_OR_RETURN(Value * dict, TopKind(Kind::kDict, "SETITEMS"));
        return AddPairs(dict, kv);
      }
      case kEmptySet:
        return PushNew(Kind::kSet).status();
      case kAddItems: {
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        LASTCOT_ASSIGN_OR_RETURN(Value * set, TopKind(Kind::kSet, "ADDITEMS"));
        set->items.insert(set->items.end(), items.begin(), items.end());
        return Status::Ok();
      }
      case kFrozenSet: {
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        return PushSequence(Kind::kSet, std::move(items));
      }
      case kGlobal: {
        LASTCOT_ASSIGN_OR_RETURN(std::string_view module, ReadLine("GLOBAL"));
        LASTCOT_ASSIGN_OR_RETURN(std::string_view name, ReadLine("GLOBAL"));
        return PushGlobal(module, name);
      }
      case kStackGlobal: {
        LASTCOT_ASSIGN_OR_RETURN(Value * name, PopKind(Kind::kString, "STACK_GLOBAL name"));
        LASTCOT_ASSIGN_OR_RETURN(Value * module, PopKind(Kind::kString, "STACK_GLOBAL module"));
        return PushGlobal(module->text, name->text);
      }
      case kInst: {  // module\nname\n, arguments since MARK
        LASTCOT_ASSIGN_OR_RETURN(std::string_view module, ReadLine("INST"));
        LASTCOT_ASSIGN_OR_RETURN(std::string_view name, ReadLine("INST"));
        LASTCOT_RETURN_IF_ERROR(PushGlobal(module, name));
        LASTCOT_ASSIGN_OR_RETURN(Value * cls, Pop());
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        return CallWithItems(cls, std::move(items));
      }
      case kObj: {  // MARK cls args... OBJ
        LASTCOT_ASSIGN_OR_RETURN(auto items, PopMark());
        if (items.empty() || items[0]->kind != Kind::kGlobal) return Bad("OBJ without a class");
        const Value* cls = items[0];
        items.erase(items.begin());
        return CallWithItems(cls, std::move(items));
      }
      case kReduce: {
        LASTCOT_ASSIGN_OR_RETURN(Value * args, PopKind(Kind::kTuple, "REDUCE arguments"));
        LASTCOT_ASSIGN_OR_RETURN(Value * fn, PopKind(Kind::kGlobal, "REDUCE callable"));
        LASTCOT_ASSIGN_OR_RETURN(Value * v, Call(fn, args));
        return Push(v);
      }
      case kNewObj: {
        LASTCOT_ASSIGN_OR_RETURN(Value * args, PopKind(Kind::kTuple, "NEWOBJ arguments"));
        LASTCOT_ASSIGN_OR_RETURN(Value * cls, PopKind(Kind::kGlobal, "NEWOBJ class"));
        LASTCOT_ASSIGN_OR_RETURN(Value * v, NewObject(cls, args));
        return Push(v);
      }
      case kNewObjEx: {
        LASTCOT_ASSIGN_OR_RETURN(Value * kwargs,
                                 PopKind(Kind::kDict, "NEWOBJ_EX keyword arguments"));
        LASTCOT_ASSIGN_OR_RETURN(Value * args, PopKind(Kind::kTuple, "NEWOBJ_EX arguments"));
        LASTCOT_ASSIGN_OR_RETURN(Value * cls, PopKind(Kind::kGlobal, "NEWOBJ_EX class"));
        if (!kwargs->entries.empty()) return Bad("NEWOBJ_EX keyword arguments are not supported");
        LASTCOT_ASSIGN_OR_RETURN(Value * v, NewObject(cls, args));
        return Push(v);
      }
      case kBuild:
        return Build();
      case kPut: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t i, LineIndex("PUT"));
        return MemoPut(i);
      }
      case kBinPut: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t i, ReadUint(1, "BINPUT"));
        return MemoPut(i);
      }
      case kLongBinPut: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t i, ReadUint(4, "LONG_BINPUT"));
        return MemoPut(i);
      }
      case kMemoize:
        return MemoPut(memo_.size());
      case kGet: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t i, LineIndex("GET"));
        return MemoGet(i);
      }
      case kBinGet: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t i, ReadUint(1, "BINGET"));
        return MemoGet(i);
      }
      case kLongBinGet: {
        LASTCOT_ASSIGN_OR_RETURN(uint64_t i, ReadUint(4, "LONG_BINGET"));
        return MemoGet(i);
      }
      case kString:
        return Bad("opcode STRING (protocol 0 py2 str) is not supported");
      case kPersId:
      case kBinPersId:
        return Bad("persistent ids are not supported");
      case kExt1:
      case kExt2:
      case kExt4:
        return Bad("copyreg extension codes are not supported");
      default: {
        char hex[8];
        std::snprintf(hex, sizeof hex, "0x%02x", op);
        return Bad(std::string("unknown opcode ") + hex);
      }
    }
  }

  Status CallWithItems(const Value* fn, std::vector<const Value*> items) {
    LASTCOT_ASSIGN_OR_RETURN(Value * args, New(Kind::kTuple));
    args->items = std::move(items);
    LASTCOT_ASSIGN_OR_RETURN(Value * v, Call(fn, args));
    return Push(v);
  }

  // The memo lets a pickle build cycles and arbitrarily deep nesting; both would make the plain
  // recursion every consumer writes loop or overflow. One iterative pass over the result rejects
  // them, so the returned graph is a DAG of bounded depth.
  Status CheckGraph(const Value* root) {
    op_pos_ = pos_ - 1;                            // errors here point at STOP
    std::unordered_map<const Value*, int> height;  // 0 while on the current path
    struct Frame {
      const Value* v;
      size_t next;
      int h;
    };
    std::vector<Frame> path = {{root, 0, 1}};
    height[root] = 0;
    while (!path.empty()) {
      Frame& f = path.back();
      if (f.next == ChildCount(*f.v)) {
        const int h = f.h;
        height[f.v] = h;
        path.pop_back();
        if (!path.empty()) path.back().h = std::max(path.back().h, h + 1);
        continue;
      }
      const Value* c = ChildAt(*f.v, f.next++);
      auto [it, inserted] = height.try_emplace(c, 0);
      if (!inserted) {
        if (it->second == 0) return Bad("the pickle contains a reference cycle (not supported)");
        f.h = std::max(f.h, it->second + 1);
      } else if (static_cast<int>(path.size()) >= limits_.max_depth) {
        return Bad("values nested deeper than " + std::to_string(limits_.max_depth));
      } else {
        path.push_back({c, 0, 1});
      }
    }
    if (height[root] > limits_.max_depth) {
      return Bad("values nested deeper than " + std::to_string(limits_.max_depth));
    }
    return Status::Ok();
  }

  std::string_view in_;
  Limits limits_;
  int64_t expansion_budget_;
  size_t pos_ = 0;
  size_t op_pos_ = 0;
  std::vector<Value*> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, Value*> memo_;
  Value* none_ = nullptr;
  Value* true_ = nullptr;
  Value* false_ = nullptr;
  Document doc_;
};

Result<Document> Unpickle(std::string_view data, const Limits& limits) {
  return Unpickler(data, limits).Run();
}

}  // namespace lastcot::pickle
