#include "pipeline/frames.h"

#include <set>
#include <string>

namespace lastcot {

Result<JsonLines> JsonLines::Open(const std::string& path, const std::string& producer) {
  JsonLines j;
  j.in_ = std::make_unique<std::ifstream>(path);
  j.path_ = path;
  j.producer_ = producer;
  if (!*j.in_) return NotFound("cannot read " + path + " (run " + producer + " first)");
  return j;
}

Result<Json> JsonLines::Next() {
  std::string line;
  ++line_;
  if (!std::getline(*in_, line)) {
    return InvalidData(path_ + " has fewer lines than the ingest output has episodes (re-run " +
                       producer_ + ")");
  }
  try {
    return Json::parse(line);
  } catch (const std::exception& e) {
    return InvalidData(path_ + " line " + std::to_string(line_) + ": " + e.what() + " (re-run " +
                       producer_ + ")");
  }
}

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
