#include "stages/keyframes/keyframes.h"

#include "pipeline/json_util.h"

#include <algorithm>
#include <cmath>
#include <set>
#include <sstream>

namespace lastcot::keyframes {
namespace {

constexpr int kMaxHorizon = 10000;

std::string Num(double v) {
  std::ostringstream os;
  os.precision(17);
  os << v;
  return os.str();
}

bool IsKeyframePolicy(Policy p) {
  return p == Policy::kPerAct || p == Policy::kPerActClamped || p == Policy::kLift3d;
}

Status OptError(const std::string& field, const std::string& what) {
  return InvalidArgument("keyframes options: " + field + " " + what);
}

}  // namespace

const char* PolicyName(Policy p) {
  switch (p) {
    case Policy::kPerAct: return "peract";
    case Policy::kPerActClamped: return "peract_clamped";
    case Policy::kLift3d: return "lift3d";
    case Policy::kStride: return "stride";
  }
  return "?";
}

const char* FuturePaddingName(FuturePadding p) {
  switch (p) {
    case FuturePadding::kRepeatLast: return "repeat_last";
    case FuturePadding::kDrop: return "drop";
    case FuturePadding::kZeros: return "zeros";
  }
  return "?";
}

const char* SlowStepsName(SlowSteps s) {
  switch (s) {
    case SlowSteps::kDefault: return "default";
    case SlowSteps::kAllFrames: return "all_frames";
    case SlowSteps::kKeyframes: return "keyframes";
  }
  return "?";
}

const char* ReasonName(Reason r) {
  switch (r) {
    case Reason::kGripperChange: return "gripper_change";
    case Reason::kStopped: return "stopped";
    case Reason::kLast: return "last";
  }
  return "?";
}

Result<Policy> ParsePolicy(const std::string& name) {
  for (Policy p : {Policy::kPerAct, Policy::kPerActClamped, Policy::kLift3d, Policy::kStride}) {
    if (name == PolicyName(p)) return p;
  }
  return InvalidArgument("keyframes options: policy: unknown name '" + name +
                         "' (expected peract, peract_clamped, lift3d or stride)");
}

Result<FuturePadding> ParseFuturePadding(const std::string& name) {
  for (FuturePadding p : {FuturePadding::kRepeatLast, FuturePadding::kDrop, FuturePadding::kZeros}) {
    if (name == FuturePaddingName(p)) return p;
  }
  return InvalidArgument("keyframes options: padding: unknown name '" + name +
                         "' (expected repeat_last, drop or zeros)");
}

Result<SlowSteps> ParseSlowSteps(const std::string& name) {
  for (SlowSteps s : {SlowSteps::kDefault, SlowSteps::kAllFrames, SlowSteps::kKeyframes}) {
    if (name == SlowStepsName(s)) return s;
  }
  return InvalidArgument("keyframes options: slow_steps: unknown name '" + name +
                         "' (expected default, all_frames or keyframes)");
}

std::string ReasonsToString(uint32_t reasons) {
  std::string out;
  for (Reason r : {Reason::kGripperChange, Reason::kStopped, Reason::kLast}) {
    if (reasons & static_cast<uint32_t>(r)) {
      if (!out.empty()) out += "|";
      out += ReasonName(r);
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Options

Status Options::Validate() const {
  switch (policy) {
    case Policy::kPerAct: case Policy::kPerActClamped: case Policy::kLift3d: case Policy::kStride:
      break;
    default:
      return OptError("policy", "is not a known policy (" +
                                    std::to_string(static_cast<int>(policy)) + ")");
  }
  if (!std::isfinite(stopped_velocity_atol) || stopped_velocity_atol < 0) {
    return OptError("stopped_velocity_atol", "must be finite and >= 0 (got " +
                                                 Num(stopped_velocity_atol) + ")");
  }
  if (stopped_buffer < 0) {
    return OptError("stopped_buffer", "must be >= 0 (got " + std::to_string(stopped_buffer) + ")");
  }
  if (lift3d_min_gap < 1) {
    return OptError("lift3d_min_gap", "must be >= 1 (got " + std::to_string(lift3d_min_gap) + ")");
  }
  if (stride < 1) {
    return OptError("stride", "must be >= 1 (got " + std::to_string(stride) + ")");
  }
  if (horizon < 1 || horizon > kMaxHorizon) {
    return OptError("horizon", "must be in 1.." + std::to_string(kMaxHorizon) + " (got " +
                                   std::to_string(horizon) + ")");
  }
  switch (padding) {
    case FuturePadding::kRepeatLast: case FuturePadding::kDrop: case FuturePadding::kZeros: break;
    default:
      return OptError("padding", "is not a known padding (" +
                                     std::to_string(static_cast<int>(padding)) + ")");
  }
  switch (slow_steps) {
    case SlowSteps::kDefault: case SlowSteps::kAllFrames: case SlowSteps::kKeyframes: break;
    default:
      return OptError("slow_steps", "is not a known mode (" +
                                        std::to_string(static_cast<int>(slow_steps)) + ")");
  }
  if (slow_steps == SlowSteps::kKeyframes && policy == Policy::kStride) {
    return OptError("slow_steps", "'keyframes' needs a keyframe policy, not 'stride'");
  }
  if (ee_position_dims.empty()) return OptError("ee_position_dims", "must not be empty");
  std::set<int> seen;
  for (int d : ee_position_dims) {
    if (d < 0) return OptError("ee_position_dims", "has a negative index (" + std::to_string(d) + ")");
    if (!seen.insert(d).second) {
      return OptError("ee_position_dims", "repeats index " + std::to_string(d));
    }
  }
  if (!std::isfinite(ee_speed_threshold) || ee_speed_threshold < 0) {
    return OptError("ee_speed_threshold", "must be finite and >= 0 (got " +
                                              Num(ee_speed_threshold) + ")");
  }
  return Status::Ok();
}

nlohmann::json Options::ToJson() const {
  return nlohmann::json{
      {"policy", PolicyName(policy)},
      {"stopped_velocity_atol", stopped_velocity_atol},
      {"stopped_buffer", stopped_buffer},
      {"lift3d_min_gap", lift3d_min_gap},
      {"stride", stride},
      {"horizon", horizon},
      {"padding", FuturePaddingName(padding)},
      {"slow_steps", SlowStepsName(slow_steps)},
      {"ee_position_dims", ee_position_dims},
      {"ee_speed_threshold", ee_speed_threshold},
      {"allow_missing_gripper", allow_missing_gripper},
  };
}

Result<Options> Options::FromJson(const nlohmann::json& j) {
  if (!j.is_object()) {
    return InvalidArgument(std::string("keyframes options: expected a JSON object, got ") +
                           j.type_name());
  }
  static const std::set<std::string> kKnown = {
      "policy", "stopped_velocity_atol", "stopped_buffer", "lift3d_min_gap", "stride", "horizon",
      "padding", "slow_steps", "ee_position_dims", "ee_speed_threshold", "allow_missing_gripper"};
  std::string unknown;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (!kKnown.count(it.key())) unknown += (unknown.empty() ? "" : ", ") + it.key();
  }
  if (!unknown.empty()) {
    return InvalidArgument("keyframes options: unknown key(s): " + unknown + " (known: policy, "
                           "stopped_velocity_atol, stopped_buffer, lift3d_min_gap, stride, "
                           "horizon, padding, slow_steps, ee_position_dims, ee_speed_threshold, "
                           "allow_missing_gripper)");
  }
  auto type_error = [](const std::string& key, const char* want, const nlohmann::json& v) {
    return InvalidArgument("keyframes options: " + key + ": expected " + want + ", got " +
                           v.type_name() + " " + DumpLine(v));
  };
  Options o;
  auto get_double = [&](const char* key, double* out) -> Status {
    if (!j.contains(key)) return Status::Ok();
    const auto& v = j.at(key);
    if (!v.is_number()) return type_error(key, "a number", v);
    *out = v.get<double>();
    return Status::Ok();
  };
  auto get_int = [&](const char* key, int* out) -> Status {
    if (!j.contains(key)) return Status::Ok();
    const auto& v = j.at(key);
    if (!v.is_number_integer()) return type_error(key, "an integer", v);
    const int64_t x = v.get<int64_t>();
    if (x < INT32_MIN || x > INT32_MAX) return type_error(key, "a 32-bit integer", v);
    *out = static_cast<int>(x);
    return Status::Ok();
  };
  auto get_name = [&](const char* key, std::string* out) -> Status {
    if (!j.contains(key)) return Status::Ok();
    const auto& v = j.at(key);
    if (!v.is_string()) return type_error(key, "a string", v);
    *out = v.get<std::string>();
    return Status::Ok();
  };
  std::string name;
  if (j.contains("policy")) {
    LASTCOT_RETURN_IF_ERROR(get_name("policy", &name));
    LASTCOT_ASSIGN_OR_RETURN(o.policy, ParsePolicy(name));
  }
  if (j.contains("padding")) {
    LASTCOT_RETURN_IF_ERROR(get_name("padding", &name));
    LASTCOT_ASSIGN_OR_RETURN(o.padding, ParseFuturePadding(name));
  }
  if (j.contains("slow_steps")) {
    LASTCOT_RETURN_IF_ERROR(get_name("slow_steps", &name));
    LASTCOT_ASSIGN_OR_RETURN(o.slow_steps, ParseSlowSteps(name));
  }
  LASTCOT_RETURN_IF_ERROR(get_double("stopped_velocity_atol", &o.stopped_velocity_atol));
  LASTCOT_RETURN_IF_ERROR(get_int("stopped_buffer", &o.stopped_buffer));
  LASTCOT_RETURN_IF_ERROR(get_int("lift3d_min_gap", &o.lift3d_min_gap));
  LASTCOT_RETURN_IF_ERROR(get_int("stride", &o.stride));
  LASTCOT_RETURN_IF_ERROR(get_int("horizon", &o.horizon));
  LASTCOT_RETURN_IF_ERROR(get_double("ee_speed_threshold", &o.ee_speed_threshold));
  if (j.contains("ee_position_dims")) {
    const auto& v = j.at("ee_position_dims");
    if (!v.is_array()) return type_error("ee_position_dims", "an array of integers", v);
    o.ee_position_dims.clear();
    for (const auto& e : v) {
      if (!e.is_number_integer() || e.get<int64_t>() < INT32_MIN || e.get<int64_t>() > INT32_MAX) {
        return type_error("ee_position_dims", "an array of integers", v);
      }
      o.ee_position_dims.push_back(static_cast<int>(e.get<int64_t>()));
    }
  }
  if (j.contains("allow_missing_gripper")) {
    const auto& v = j.at("allow_missing_gripper");
    if (!v.is_boolean()) return type_error("allow_missing_gripper", "a boolean", v);
    o.allow_missing_gripper = v.get<bool>();
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

// ---------------------------------------------------------------------------------------------
// Keyframe discovery

Result<std::vector<Keyframe>> DiscoverKeyframes(const std::vector<double>& gripper_open,
                                                const NamedMatrix& joint_velocities,
                                                const NamedMatrix& state, const Options& opt,
                                                bool* used_fallback) {
  LASTCOT_RETURN_IF_ERROR(opt.Validate());
  if (!IsKeyframePolicy(opt.policy)) {
    return InvalidArgument(std::string("keyframes: policy '") + PolicyName(opt.policy) +
                           "' does not discover keyframes");
  }
  const int64_t n = static_cast<int64_t>(gripper_open.size());
  if (n == 0) return InvalidData("keyframes: gripper_open is empty (no steps)");
  if (used_fallback) *used_fallback = false;

  // small[i]: np.allclose(obs.joint_velocities, 0, atol=delta), or the EE-speed fallback.
  std::vector<char> small(n, 0);
  if (!joint_velocities.empty()) {
    if (joint_velocities.rows != n) {
      return InvalidData("keyframes: joint_velocities has " + std::to_string(joint_velocities.rows) +
                         " rows, gripper_open has " + std::to_string(n) + " steps");
    }
    const int64_t cols = joint_velocities.cols();
    for (int64_t i = 0; i < n; ++i) {
      const double* row = joint_velocities.row(i);
      bool all = true;
      // |v - 0| <= atol + rtol * |0|; false for NaN and +-inf, as in numpy.
      for (int64_t c = 0; c < cols && all; ++c) all = std::abs(row[c]) <= opt.stopped_velocity_atol;
      small[i] = all;
    }
  } else {
    if (state.empty()) {
      return NotFound("keyframes: no joint_velocities and no state to compute the end-effector "
                      "speed fallback from");
    }
    if (state.rows != n) {
      return InvalidData("keyframes: state has " + std::to_string(state.rows) +
                         " rows, gripper_open has " + std::to_string(n) + " steps");
    }
    for (int d : opt.ee_position_dims) {
      if (d >= state.cols()) {
        return InvalidArgument("keyframes: ee_position_dims index " + std::to_string(d) +
                               " is outside the state (" + std::to_string(state.cols()) +
                               " dims)");
      }
    }
    if (used_fallback) *used_fallback = true;
    for (int64_t i = 0; i < n; ++i) {
      double speed = 0.0;
      if (n >= 2) {
        const int64_t lo = (i == 0) ? 0 : i - 1;
        const int64_t hi = (i == n - 1) ? n - 1 : i + 1;
        const double scale = (hi - lo == 2) ? 0.5 : 1.0;
        double sq = 0.0;
        for (int d : opt.ee_position_dims) {
          const double g = (state.at(hi, d) - state.at(lo, d)) * scale;
          sq += g * g;
        }
        speed = std::sqrt(sq);
      }
      small[i] = speed <= opt.ee_speed_threshold;  // false for NaN
    }
  }

  // demo[j] for j in {i-1, i-2}: Python wraps negative indices; 3D Diffuser Actor clamps to 0.
  const bool clamp = opt.policy == Policy::kPerActClamped;
  auto g_at = [&](int64_t j) -> double {
    if (j < 0) j = clamp ? 0 : j + n;
    return gripper_open[j];
  };

  std::vector<Keyframe> kps;
  double prev_gripper_open = gripper_open[0];
  int64_t stopped_buffer = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double obs = gripper_open[i];
    // _is_stopped
    const bool next_is_not_final = i == n - 2;
    const bool gripper_state_no_change =
        i < n - 2 && (obs == gripper_open[i + 1] && obs == g_at(i - 1) && g_at(i - 2) == g_at(i - 1));
    const bool stopped = stopped_buffer <= 0 && small[i] && !next_is_not_final &&
                         gripper_state_no_change;
    stopped_buffer = stopped ? opt.stopped_buffer : stopped_buffer - 1;
    const bool last = i == n - 1;
    uint32_t reasons = 0;
    if (obs != prev_gripper_open) reasons |= static_cast<uint32_t>(Reason::kGripperChange);
    if (last) reasons |= static_cast<uint32_t>(Reason::kLast);
    if (stopped) reasons |= static_cast<uint32_t>(Reason::kStopped);
    if (i != 0 && reasons != 0) {
      kps.push_back({i, reasons});
      if (opt.policy == Policy::kLift3d && kps.size() > 1 &&
          kps[kps.size() - 1].index - kps[kps.size() - 2].index <= opt.lift3d_min_gap) {
        kps.erase(kps.end() - 2);
      }
    }
    prev_gripper_open = obs;
  }
  if (kps.size() > 1 && kps[kps.size() - 1].index - 1 == kps[kps.size() - 2].index) {
    kps.erase(kps.end() - 2);
  }
  return kps;
}

// ---------------------------------------------------------------------------------------------
// Samples

std::vector<Sample> MakeSamples(int64_t num_steps, const std::vector<Keyframe>& keyframes,
                                const Options& opt) {
  std::vector<Sample> out;
  if (num_steps <= 0) return out;
  const bool stride_policy = opt.policy == Policy::kStride;
  const int64_t h = opt.horizon;

  std::vector<int64_t> slow;
  const bool all_frames = opt.slow_steps == SlowSteps::kAllFrames ||
                          (stride_policy && opt.slow_steps == SlowSteps::kDefault);
  if (all_frames) {
    slow.resize(num_steps);
    for (int64_t i = 0; i < num_steps; ++i) slow[i] = i;
  } else {
    slow.push_back(0);
    for (size_t k = 0; k + 1 < keyframes.size(); ++k) {
      if (keyframes[k].index > slow.back()) slow.push_back(keyframes[k].index);
    }
  }

  std::vector<int64_t> kf_idx;
  kf_idx.reserve(keyframes.size());
  for (const Keyframe& k : keyframes) kf_idx.push_back(k.index);

  out.reserve(slow.size());
  std::vector<int64_t> valid;
  for (int64_t s : slow) {
    valid.clear();
    if (stride_policy) {
      for (int64_t k = 1; k <= h; ++k) {
        const int64_t f = s + static_cast<int64_t>(opt.stride) * k;
        if (f >= num_steps) break;
        valid.push_back(f);
      }
    } else {
      auto it = std::upper_bound(kf_idx.begin(), kf_idx.end(), s);
      for (; it != kf_idx.end() && static_cast<int64_t>(valid.size()) < h; ++it) {
        valid.push_back(*it);
      }
    }
    if (static_cast<int64_t>(valid.size()) < h && opt.padding == FuturePadding::kDrop) continue;
    Sample smp;
    smp.slow_step = s;
    smp.future.reserve(h);
    for (int64_t f : valid) smp.future.push_back({f, true});
    const int64_t pad_index = opt.padding == FuturePadding::kZeros
                                  ? -1
                                  : (valid.empty() ? num_steps - 1 : valid.back());
    while (static_cast<int64_t>(smp.future.size()) < h) smp.future.push_back({pad_index, false});
    out.push_back(std::move(smp));
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Episode

Result<EpisodeKeyframes> ComputeEpisodeKeyframes(const Episode& ep, const Options& opt) {
  LASTCOT_RETURN_IF_ERROR(opt.Validate());
  const int64_t n = ep.num_steps();
  if (n <= 0) return InvalidData("keyframes: episode has no steps (timestamps_s is empty)");
  EpisodeKeyframes out;
  if (opt.policy == Policy::kStride) {
    out.samples = MakeSamples(n, {}, opt);
    return out;
  }

  std::vector<double> gripper = ep.gripper_open;
  if (gripper.empty()) {
    if (!opt.allow_missing_gripper) {
      return NotFound(std::string("keyframes: policy '") + PolicyName(opt.policy) +
                      "' needs gripper_open, which this episode lacks (use policy 'stride', or "
                      "set allow_missing_gripper to treat the gripper as constant)");
    }
    gripper.assign(n, 1.0);
  }
  if (static_cast<int64_t>(gripper.size()) != n) {
    return InvalidData("keyframes: gripper_open has " + std::to_string(gripper.size()) +
                       " entries, episode has " + std::to_string(n) + " steps");
  }
  for (int64_t i = 0; i < n; ++i) {
    if (!std::isfinite(gripper[i])) {
      return InvalidData("keyframes: step " + std::to_string(i) + ": gripper_open is not finite (" +
                         Num(gripper[i]) + ")");
    }
  }
  const NamedMatrix& jv = ep.joint_velocities;
  if (!jv.empty()) {
    if (jv.rows != n) {
      return InvalidData("keyframes: joint_velocities has " + std::to_string(jv.rows) +
                         " rows, episode has " + std::to_string(n) + " steps");
    }
    if (static_cast<int64_t>(jv.values.size()) != jv.rows * jv.cols()) {
      return Internal("keyframes: joint_velocities values size does not match rows x names");
    }
    for (int64_t i = 0; i < n; ++i) {
      for (int64_t c = 0; c < jv.cols(); ++c) {
        if (!std::isfinite(jv.at(i, c))) {
          return InvalidData("keyframes: step " + std::to_string(i) + ": joint_velocities[" +
                             jv.names[c] + "] is not finite (" + Num(jv.at(i, c)) + ")");
        }
      }
    }
  } else {
    const NamedMatrix& st = ep.state;
    if (st.empty()) {
      return NotFound("keyframes: episode has neither joint_velocities nor a state to compute the "
                      "end-effector speed fallback from");
    }
    if (st.rows != n) {
      return InvalidData("keyframes: state has " + std::to_string(st.rows) +
                         " rows, episode has " + std::to_string(n) + " steps");
    }
    if (static_cast<int64_t>(st.values.size()) != st.rows * st.cols()) {
      return Internal("keyframes: state values size does not match rows x names");
    }
    for (int d : opt.ee_position_dims) {
      if (d >= st.cols()) {
        return InvalidArgument("keyframes: ee_position_dims index " + std::to_string(d) +
                               " is outside the state (" + std::to_string(st.cols()) + " dims)");
      }
      for (int64_t i = 0; i < n; ++i) {
        if (!std::isfinite(st.at(i, d))) {
          return InvalidData("keyframes: step " + std::to_string(i) + ": state[" + st.names[d] +
                             "] is not finite (" + Num(st.at(i, d)) + ")");
        }
      }
    }
  }
  bool fallback = false;
  LASTCOT_ASSIGN_OR_RETURN(out.keyframes,
                           DiscoverKeyframes(gripper, jv, ep.state, opt, &fallback));
  out.used_velocity_fallback = fallback;
  out.samples = MakeSamples(n, out.keyframes, opt);
  return out;
}

nlohmann::json ToJson(const EpisodeKeyframes& k) {
  nlohmann::json kfs = nlohmann::json::array();
  for (const Keyframe& f : k.keyframes) {
    nlohmann::json reasons = nlohmann::json::array();
    for (Reason r : {Reason::kGripperChange, Reason::kStopped, Reason::kLast}) {
      if (f.has(r)) reasons.push_back(ReasonName(r));
    }
    kfs.push_back({{"index", f.index}, {"reasons", reasons}});
  }
  nlohmann::json samples = nlohmann::json::array();
  for (const Sample& s : k.samples) {
    nlohmann::json idx = nlohmann::json::array(), valid = nlohmann::json::array();
    for (const FutureStep& f : s.future) {
      idx.push_back(f.index);
      valid.push_back(f.valid);
    }
    samples.push_back({{"slow_step", s.slow_step}, {"future", idx}, {"valid", valid}});
  }
  return {{"keyframes", kfs}, {"samples", samples},
          {"used_velocity_fallback", k.used_velocity_fallback}};
}

}  // namespace lastcot::keyframes
