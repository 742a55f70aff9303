// Status and Result<T>: how lastcot reports failures of anything touching files or user data.
//
// Input problems are never asserts or aborts: a reader returns a Status whose message carries the
// context a user needs to find the bad data, added on the way up:
//
//   Result<Episode> r = reader.Read(i);
//   if (!r.ok()) return r.status().WithContext("episode bridge/17");
//   // -> "episode bridge/17: step 4: observation/image_0: JPEG decode failed: ..."
//
// Asserts are kept for programmer mistakes only (e.g. value() on an error Result).
#pragma once

#include <cassert>
#include <optional>
#include <string>
#include <utility>

namespace lastcot {

enum class StatusCode {
  kOk = 0,
  kInvalidArgument,  // bad options or recipe
  kNotFound,         // missing file, key or feature
  kDataLoss,         // corrupt or truncated input (CRC mismatch, short read)
  kInvalidData,      // well-formed but wrong content (shape, dtype, NaN, forbidden pickle global)
  kIoError,          // the OS refused (permissions, disk full)
  kInternal,
};

const char* StatusCodeName(StatusCode code);

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}

  static Status Ok() { return Status(); }
  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }

  // Prefixes context: Status(kDataLoss, "CRC mismatch").WithContext("file x") -> "file x: CRC...".
  Status WithContext(const std::string& context) const& {
    if (ok()) return *this;
    return Status(code_, context + ": " + message_);
  }
  Status WithContext(const std::string& context) && {
    if (ok()) return std::move(*this);
    message_ = context + ": " + message_;
    return std::move(*this);
  }
  std::string ToString() const;

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
};

inline Status InvalidArgument(std::string m) { return {StatusCode::kInvalidArgument, std::move(m)}; }
inline Status NotFound(std::string m) { return {StatusCode::kNotFound, std::move(m)}; }
inline Status DataLoss(std::string m) { return {StatusCode::kDataLoss, std::move(m)}; }
inline Status InvalidData(std::string m) { return {StatusCode::kInvalidData, std::move(m)}; }
inline Status IoError(std::string m) { return {StatusCode::kIoError, std::move(m)}; }
inline Status Internal(std::string m) { return {StatusCode::kInternal, std::move(m)}; }

template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : value_(std::move(value)) {}  // NOLINT: implicit by design
  Result(Status status) : status_(std::move(status)) {  // NOLINT
    assert(!status_.ok() && "Result constructed from an OK status without a value");
  }
  bool ok() const { return value_.has_value(); }
  const Status& status() const { return status_; }
  T& value() & {
    assert(ok());
    return *value_;
  }
  const T& value() const& {
    assert(ok());
    return *value_;
  }
  T&& value() && {
    assert(ok());
    return std::move(*value_);
  }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }

 private:
  std::optional<T> value_;
  Status status_;
};

}  // namespace lastcot

// Early-return helpers, in the manner of Arrow's ARROW_RETURN_NOT_OK / ARROW_ASSIGN_OR_RAISE.
#define LASTCOT_RETURN_IF_ERROR(expr)           \
  do {                                          \
    ::lastcot::Status _st = (expr);             \
    if (!_st.ok()) return _st;                  \
  } while (0)

#define LASTCOT_CONCAT_INNER(a, b) a##b
#define LASTCOT_CONCAT(a, b) LASTCOT_CONCAT_INNER(a, b)
#define LASTCOT_ASSIGN_OR_RETURN(lhs, expr) \
  LASTCOT_ASSIGN_OR_RETURN_IMPL(LASTCOT_CONCAT(_res_, __LINE__), lhs, expr)
#define LASTCOT_ASSIGN_OR_RETURN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                                  \
  if (!tmp.ok()) return tmp.status();                 \
  lhs = std::move(tmp).value()
