#include "pipeline/frames.h"

#include <set>
#include <string>

namespace lastcot {

Result<std::vector<int64_t>> NeededSteps(const Json& line, int64_t num_steps) {
  std::set<int64_t> steps;
  auto add = [&](const Json& v) -> Status {
    if (!v.is_number_integer()) return InvalidData("keyframes.jsonl: step index is not an integer");
    const int64_t s = v.get<int64_t>();
    if (s < 0) return Status::Ok();  // zero padding: no frame
    if (s >= num_steps) {
      return InvalidData("keyframes.jsonl references step " + std::to_string(s) + " but the "
                         "episode has " + std::to_string(num_steps) + " steps (re-run keyframes)");
    }
    steps.insert(s);
    return Status::Ok();
  };
  if (!line.contains("samples") || !line["samples"].is_array()) {
    return InvalidData("keyframes.jsonl: the episode's line has no samples");
  }
  for (const Json& sample : line["samples"]) {
    LASTCOT_RETURN_IF_ERROR(add(sample.value("slow_step", Json())));
    for (const Json& f : sample.value("future", Json::array())) LASTCOT_RETURN_IF_ERROR(add(f));
  }
  return std::vector<int64_t>(steps.begin(), steps.end());
}

}  // namespace lastcot
