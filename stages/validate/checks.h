// The validate stage's data-quality checks on one canonical episode: pure functions of the
// episode, its keyframes line and the options, so they run on worker threads and their findings
// do not depend on the thread count. Dataset-level checks (duplicate episodes) and the episodes
// ingest could not read are added by the stage (validate_stage.cc).
//
// Every check has a name, a severity and thresholds (recipe `validate.checks.<name>`); a finding
// names the episode, the step (-1 = the whole episode) and what was seen:
//   {"check": "black_frame", "severity": "warning", "step": 7, "camera": "front",
//    "value": 1.2, "message": "camera front: mean intensity 1.2 < 8 (black frame)"}
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(ValidateOptions o, ValidateOptions::FromJson(recipe["validate"]));
//   std::vector<Finding> f = CheckEpisode(episode, keyframes_line, o);
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/json_util.h"
#include "pipeline/status.h"

namespace lastcot {

enum class Severity { kInfo = 0, kWarning = 1, kError = 2 };
const char* SeverityName(Severity s);  // "info", "warning", "error"

struct Finding {
  std::string check;
  Severity severity = Severity::kWarning;
  int64_t step = -1;   // -1: the episode as a whole
  std::string camera;  // for image / depth checks
  double value = 0.0;  // the measured quantity (NaN when not numeric)
  std::string message;
};

// One check's configuration: enabled, severity, and its thresholds (documented per check in
// kChecks in checks.cc and in the table of docs/validation.md).
struct CheckConfig {
  bool enabled = true;
  Severity severity = Severity::kWarning;
  std::map<std::string, double> thresholds;
  double Get(const std::string& key) const { return thresholds.at(key); }
};

// How an action relates to the state, for the consistency check (the recipe declares it):
//   delta:    action[t][a_i] ~ state[t+1][s_i] - state[t][s_i]
//   absolute: action[t][a_i] ~ state[t+1][s_i]    (a commanded target)
struct ActionRelation {
  std::string kind;  // "delta" | "absolute"; empty = no consistency check
  std::vector<std::string> state, action;  // dimension names, paired in order
};

struct ValidateOptions {
  std::map<std::string, CheckConfig> checks;  // every known check, defaults filled in
  // Per-dimension bounds: {state: {x: [lo, hi]}, action: {...}}; empty = no limits check.
  std::map<std::string, std::pair<double, double>> state_limits, action_limits;
  ActionRelation relation;
  // The pixel checks (black, saturated, low variance, blur, decoding) run on every
  // image_every-th frame of each camera and every frame smaller than
  // small_frame_fraction of the camera's median encoded size in the episode (see CheckImages).
  // Every frame gets the header/trailer check and the byte-identical repeat check.
  int64_t image_every = 4;
  double small_frame_fraction = 0.5;
  bool quarantine = false;     // error findings exclude the episode from assembly
  int64_t max_errors = -1;     // gate: exit non-zero when error findings > this (-1 = no gate)
  double max_error_fraction = -1;  // gate on episodes with errors / episodes (-1 = no gate)
  int64_t report_episodes = 20;    // episode sections in the HTML report (the worst first)
  int64_t trace_points = 200;      // points per trace in the report (downsampled)

  Status Validate() const;
  Json ToJson() const;
  static Result<ValidateOptions> FromJson(const Json& j);
};

// The names of all checks, in report order.
const std::vector<std::string>& CheckNames();
std::string CheckDescription(const std::string& name);

// All per-episode checks. `keyframes` is the episode's line of DIR/keyframes/keyframes.jsonl
// (null when that stage has not run).
std::vector<Finding> CheckEpisode(const Episode& ep, const Json& keyframes,
                                  const ValidateOptions& o);

// Per pair of validate.action_relation: action[t] - (state[t+1] - state[t]) (delta) or
// action[t] - state[t+1] (absolute) for t < steps - 1; empty for a pair the episode lacks.
std::vector<std::vector<double>> ActionResiduals(const Episode& ep, const ActionRelation& rel);

// sha256 of the episode's states and actions (names and values): equal contents, equal hash.
std::string ContentHash(const Episode& ep);

}  // namespace lastcot
