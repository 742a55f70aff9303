// fuzz_unpickler: the safe unpickler (formats/pickle) on arbitrary bytes, with the default
// Limits and with tight ones, then a walk of the decoded value graph (each node once: the memo
// may share nodes) calling the accessors readers use (Find, AsDouble, NdArray::ToDoubles,
// Dtype::str).
//
// Contract checked: no crash, leak, hang or allocation beyond the documented limits; errors are
// Status values whose message starts with "pickle byte N: " (unpickler.h).
#include <cstdint>
#include <cstdlib>
#include <string_view>
#include <unordered_set>
#include <vector>

#include "formats/pickle/unpickler.h"

namespace {

using lastcot::pickle::Kind;
using lastcot::pickle::Value;

void Walk(const Value* root) {
  std::unordered_set<const Value*> seen;
  std::vector<const Value*> todo{root};
  while (!todo.empty()) {
    const Value* v = todo.back();
    todo.pop_back();
    if (v == nullptr || !seen.insert(v).second) continue;
    (void)v->AsDouble();
    (void)v->Find("_observations");
    (void)lastcot::pickle::KindName(v->kind);
    for (const Value* c : v->items) todo.push_back(c);
    for (const auto& [k, x] : v->entries) {
      todo.push_back(k);
      todo.push_back(x);
    }
    todo.push_back(v->args);
    todo.push_back(v->state);
    if (v->kind == Kind::kDtype) (void)v->dtype.str();
    if (v->array) {
      const lastcot::pickle::NdArray& a = *v->array;
      (void)a.dtype.str();
      if (a.dtype.kind != 'O' &&
          static_cast<uint64_t>(a.size()) * static_cast<uint64_t>(a.dtype.itemsize) !=
              a.data.size()) {
        std::abort();  // NdArray::data must hold size() * itemsize bytes (unpickler.h)
      }
      auto d = a.ToDoubles();
      if (d.ok() && static_cast<int64_t>(d->size()) != a.size()) std::abort();
      for (const Value* o : a.objects) todo.push_back(o);
    }
  }
}

void Check(std::string_view bytes, const lastcot::pickle::Limits& limits) {
  auto doc = lastcot::pickle::Unpickle(bytes, limits);
  if (!doc.ok()) {
    if (doc.status().message().rfind("pickle byte ", 0) != 0) std::abort();
    return;
  }
  Walk(&doc->root());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  Check(bytes, lastcot::pickle::Limits{});
  lastcot::pickle::Limits tight;
  tight.max_memo_entries = 16;
  tight.max_stack = 32;
  tight.max_marks = 4;
  tight.max_nodes = 64;
  tight.max_depth = 4;
  tight.expansion_factor = 1;
  tight.expansion_slack = 64;
  Check(bytes, tight);
  return 0;
}
