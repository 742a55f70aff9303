// Reader -> parallel workers -> one in-order writer, joined by a bounded number of items in
// flight (TBB parallel_pipeline). This is how every stage streams over a dataset:
// - produce() runs serially and in order (framing records, listing folders);
// - transform() runs on up to `threads` threads;
// - consume() runs serially, in the order items were produced, so outputs do not depend on the
//   thread count.
// `max_in_flight` bounds memory: at most that many items exist between produce and consume.
// Stages use 2 x threads: enough to keep every worker busy while the writer lags, and small
// enough that memory is a few episodes per thread, not a function of dataset size.
//
// Usage:
//   LASTCOT_RETURN_IF_ERROR(RunOrdered<RawItem, Out>(threads, 2 * threads,
//       [&](RawItem* in) -> Result<bool> { ... return false at end; },
//       [&](RawItem&& in) -> Out { ... },
//       [&](Out&& out) -> Status { ... }));
// The first error returned by produce or consume stops the pipeline and is returned.
#pragma once

#include <tbb/global_control.h>
#include <tbb/parallel_pipeline.h>
#include <tbb/task_arena.h>

#include <atomic>
#include <functional>
#include <mutex>
#include <optional>

#include "pipeline/status.h"

namespace lastcot {

template <typename In, typename Out>
Status RunOrdered(int threads, int max_in_flight, const std::function<Result<bool>(In*)>& produce,
                  const std::function<Out(In&&)>& transform,
                  const std::function<Status(Out&&)>& consume) {
  if (threads < 1) threads = 1;
  if (max_in_flight < 1) max_in_flight = 1;
  Status first_error;
  std::atomic<bool> failed{false};
  std::mutex mu;
  auto fail = [&](Status s) {
    std::lock_guard<std::mutex> lock(mu);
    if (first_error.ok()) first_error = std::move(s);
    failed = true;
  };
  tbb::task_arena arena(threads);
  arena.execute([&] {
    tbb::parallel_pipeline(
        static_cast<size_t>(max_in_flight),
        tbb::make_filter<void, std::shared_ptr<In>>(
            tbb::filter_mode::serial_in_order,
            [&](tbb::flow_control& fc) -> std::shared_ptr<In> {
              if (failed) {
                fc.stop();
                return nullptr;
              }
              auto in = std::make_shared<In>();
              Result<bool> more = produce(in.get());
              if (!more.ok()) {
                fail(more.status());
                fc.stop();
                return nullptr;
              }
              if (!*more) {
                fc.stop();
                return nullptr;
              }
              return in;
            }) &
            tbb::make_filter<std::shared_ptr<In>, std::shared_ptr<Out>>(
                tbb::filter_mode::parallel,
                [&](std::shared_ptr<In> in) -> std::shared_ptr<Out> {
                  if (!in || failed) return nullptr;
                  return std::make_shared<Out>(transform(std::move(*in)));
                }) &
            tbb::make_filter<std::shared_ptr<Out>, void>(
                tbb::filter_mode::serial_in_order, [&](std::shared_ptr<Out> out) {
                  if (!out || failed) return;
                  Status s = consume(std::move(*out));
                  if (!s.ok()) fail(std::move(s));
                }));
  });
  return first_error;
}

}  // namespace lastcot
