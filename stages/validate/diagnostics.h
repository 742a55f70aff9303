// Stride and keyframe diagnostics: how far apart are the latent CoT targets a LaST0 sample asks
// the model to predict, for each choice of future-step spacing? (LaST0's appendix analysis, run on
// the user's own data.) For one modality (its latents, or its states when no encoder has run) it
// computes, over the whole dataset:
//
// - for each stride s in `strides`: the distance between the vector at step t and the one at
//   t + s*k, k = 1..horizon, over every t with t + s*k < steps (every frame is a slow step, as in
//   LaST0's dense data);
// - for the keyframe policy: the distance between keyframes kf[j] and kf[j+k], j + k < #keyframes
//   (frame 0 takes part only if the caller puts it in the list);
// - a PCA of all vectors (explained-variance ratios) and a 2-D scatter of a deterministic
//   subsample projected on the first components.
// Pairs never cross episodes.
//
// Metrics, per (policy, k), over the P_k pairs (a, b), with z = x standardised (see below) or raw:
//   rms_distance[k]  = sqrt( (1/P_k) * sum ||z_b - z_a||^2 )          (always computed)
//   mean_distance[k] = (1/P_k) * sum ||z_b - z_a||                    (see "passes")
//   mean_step_gap[k] = (1/P_k) * sum (b - a)    in frames (s*k for stride rows)
// and, as a scale to read them against, independent_pair_rms = sqrt(2 * trace(Cov(z))): the RMS
// distance between two vectors drawn independently from the dataset (sqrt(2 * dims) when every
// dimension is standardised). A row close to it means its targets are as unrelated as random
// frames; a row near 0 means the targets barely differ from the slow step.
//
// Standardisation (options.standardize, default on): each dimension j is divided by its dataset
// (population) standard deviation sigma_j before distances and PCA, because state vectors mix
// units (metres, radians, a 0/1 gripper) and latent dimensions have very different scales; raw
// distances would be dominated by whichever dimension has the largest numbers. A dimension whose
// values are all identical (min == max, tracked exactly) has no scale: it is left unscaled
// (sigma = 1; its differences are 0 anyway), excluded from the PCA and counted in
// "constant_dims".
//
// Passes (why the design is like this): sigma is only known after the whole dataset was seen, yet
// memory must not grow with the number of episodes. Squared distances decompose per dimension,
//   sum ||(x_b - x_a) / sigma||^2 = sum_j (1/sigma_j^2) * sum (x_bj - x_aj)^2,
// so one pass accumulating per-dimension squared differences gives the standardised RMS exactly.
// The mean of the Euclidean norm does not decompose: with standardize on it needs an OPTIONAL
// second pass over the same episodes in the same order (sigma frozen at StartSecondPass()). With
// standardize off one pass gives everything. Without the second pass "mean_distance" entries are
// null and "mean_distance_computed" is false. Pass 2 must see exactly the data of pass 1;
// Finish() checks the vector and pair counts and fails if they differ.
//
// Memory, independent of the number of episodes and steps: dims^2 doubles for the covariance
// (32 MiB at dims = 2048; dims is capped at kMaxDims), kCovarianceBlockRows * dims for the block
// that batches covariance updates, max_pca_points * dims for the scatter subsample,
// (strides + 1) * horizon * dims for the per-dimension sums, plus O(dims). Finish() temporarily
// needs about 3 * dims^2 doubles more (the covariance copy and the eigen-solver).
// Time: O(dims^2) per vector for the covariance, done as blocked rank-k updates (GEMM speed).
//
// Determinism: everything is accumulated in double, serially, in the order AddEpisode is called;
// covariance blocks are cut by global vector index, so how the vectors are split into episodes
// does not change the PCA. The scatter subsample is the max_pca_points vectors with the smallest
// SplitMix64 hash of their global index (a uniform random sample, fixed seed, no std::
// distribution whose output differs between standard libraries), listed in index order.
// Eigenvector signs: the component of largest magnitude (lowest index on ties) is positive.
//
// Usage:
//   DiagnosticsOptions opt;                                   // strides 1,2,4,8,16, H = 4
//   StrideDiagnostics diag(latent_dims, opt);
//   for (const Episode& ep : episodes) {                      // pass 1
//     LASTCOT_RETURN_IF_ERROR(diag.AddEpisode(ep.latents, ep.steps, ep.keyframes)
//                                 .WithContext("episode " + ep.id));
//   }
//   if (diag.WantsSecondPass()) {                             // optional: mean_distance
//     LASTCOT_RETURN_IF_ERROR(diag.StartSecondPass());
//     for (const Episode& ep : episodes) { ... the same AddEpisode calls, same order ... }
//   }
//   Result<Json> r = diag.Finish();
//   if (!r.ok()) return r.status().WithContext("diagnostics " + modality);
//   report["diagnostics"][modality] = *r;
//
// Output JSON (Finish()):
//   {"horizon": 4, "standardized": true, "dims": D, "num_episodes": E, "num_vectors": N,
//    "num_keyframes": K, "constant_dims": c, "mean_distance_computed": bool,
//    "independent_pair_rms": x | null,
//    "rows": [{"policy": "stride 1", "stride": 1, "rms_distance": [H], "mean_distance": [H],
//              "mean_step_gap": [H], "pairs": [H]}, ...,
//             {"policy": "keyframes", "stride": null, ...}],
//    "pca": {"components": C, "explained_variance_ratio": [C], "explained_variance": [C],
//            "num_vectors": N, "num_points": n, "points": [[pc1, pc2], ...]},
//    "options": {...}}
// An entry with zero pairs is null (distances and gap); ratios are null when the total variance
// is 0; the pca block has empty lists when there are no vectors. The caller adds "modality".
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <span>
#include <vector>

#include "pipeline/json_util.h"
#include "pipeline/status.h"

namespace lastcot {

struct DiagnosticsOptions {
  // Future-step spacings to compare, in frames. Each >= 1, distinct, at most kMaxStrides of them.
  // Default 1, 2, 4, 8, 16 (LaST0 uses 8 on LIBERO's 20 Hz data). Add larger strides for
  // high-rate sources (e.g. 50 Hz and up).
  std::vector<int> strides = {1, 2, 4, 8, 16};

  // Future steps per sample, k = 1..horizon (LaST0: H = 4). 1..kMaxHorizon.
  int horizon = 4;

  // Divide every dimension by its dataset standard deviation before distances and PCA (see the
  // file comment: dimensions of different units). Turn off to read distances in the data's own
  // units (e.g. metres for an end-effector position only state).
  bool standardize = true;

  // Principal components reported (ratios, and coordinates of each scatter point).
  // 1..kMaxPcaComponents; more than dims are reported as dims. Default 2 (a 2-D scatter).
  int pca_components = 2;

  // Vectors kept for the scatter plot (deterministic subsample, see the file comment).
  // 0..kMaxPcaPoints; costs max_pca_points * dims doubles. 0 = no scatter.
  int max_pca_points = 2000;

  static constexpr int kMaxStrides = 64;
  static constexpr int kMaxHorizon = 64;
  static constexpr int kMaxPcaComponents = 64;
  static constexpr int kMaxPcaPoints = 1000000;

  // Names the field and the violated constraint ("diagnostics options: strides[2] must be >= 1").
  Status Validate() const;
  Json ToJson() const;
  // Missing keys keep their defaults; unknown keys and wrong types are errors. Validates.
  static Result<DiagnosticsOptions> FromJson(const Json& j);
};

class StrideDiagnostics {
 public:
  // dims: length of every vector, 1..kMaxDims. Invalid dims or options are not asserted: the
  // error is kept and returned by every later call (status() shows it at once).
  StrideDiagnostics(int dims, DiagnosticsOptions options);

  // Covariance is dims^2 doubles: 8192 -> 512 MiB.
  static constexpr int kMaxDims = 8192;
  // Vectors batched per covariance rank-k update (kCovarianceBlockRows * dims doubles).
  static constexpr int kCovarianceBlockRows = 256;

  // Ok, or why the constructor's arguments are invalid.
  const Status& status() const { return init_status_; }

  // One episode: `values` is steps x dims, row-major (values[t * dims + j]); `keyframes` are step
  // indices, strictly increasing, each in [0, steps) (may be empty). Everything is checked before
  // anything is accumulated, so a failed call leaves the state unchanged (the caller may skip
  // the episode). Errors: InvalidArgument for a size mismatch or bad keyframes, InvalidData for a
  // NaN / inf ("step 3: dim 1: value is NaN"). An episode with 0 steps is accepted and counted.
  Status AddEpisode(std::span<const double> values, int64_t steps,
                    const std::vector<int64_t>& keyframes);

  // True when a second pass would add something (standardize on: mean_distance).
  bool WantsSecondPass() const { return options_.standardize; }

  // Freezes the dataset mean / sigma; later AddEpisode calls feed pass 2 (mean Euclidean distance
  // of the standardised vectors) and must repeat pass 1's calls in the same order. Fails when
  // called twice or when WantsSecondPass() is false.
  Status StartSecondPass();

  // The diagnostics JSON (see the file comment). May be called at any time, more than once; it
  // does not change the state. Fails if pass 2 did not see the same vectors and pairs as pass 1.
  Result<Json> Finish() const;

 private:
  // Accumulators of one policy (a stride, or the keyframes); index [k - 1] for k = 1..horizon.
  struct Row {
    int stride = 0;                    // 0: the keyframes row
    std::vector<double> sq_diff;       // [(k - 1) * dims + j]: sum (x_bj - x_aj)^2, raw units
    std::vector<int64_t> pairs;        // pass-1 pair counts
    std::vector<int64_t> gap_sum;      // sum (b - a), frames
    std::vector<double> norm_sum;      // sum ||z_b - z_a|| (pass 1 raw, or pass 2 standardised)
    std::vector<int64_t> pass2_pairs;  // pass-2 pair counts
  };

  using RowMajorMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

  // Adds the pair (a, b) = (x_t, x_t'), t' - t = gap, at future index k (1-based) to `row`.
  void AccumulatePair(const double* a, const double* b, int64_t gap, int k, Row* row);
  void AddToMoments(const double* x);
  void FlushCovarianceBlock();
  // Per-dimension 1/sigma (1 for constant dims) and mean, from the pass-1 moments.
  void ComputeScales(Eigen::VectorXd* mean, Eigen::VectorXd* inv_sigma,
                     std::vector<char>* constant) const;

  Status init_status_;
  int dims_ = 0;
  DiagnosticsOptions options_;
  bool second_pass_ = false;

  // Pass-1 counts.
  int64_t num_episodes_ = 0;
  int64_t num_vectors_ = 0;
  int64_t num_keyframes_ = 0;
  // Pass-2 counts (must equal pass 1's at Finish).
  int64_t pass2_episodes_ = 0;
  int64_t pass2_vectors_ = 0;

  // Moments, shifted by the first vector (`shift_`) for numerical stability.
  Eigen::VectorXd shift_;
  Eigen::VectorXd sum_;     // sum of (x - shift)
  Eigen::VectorXd sum_sq_;  // sum of (x - shift)^2, per dim
  Eigen::VectorXd min_, max_;
  Eigen::MatrixXd scatter_;  // lower triangle of sum (x - shift)(x - shift)^T
  RowMajorMatrix block_;     // pending (x - shift) rows for the next rank-k update
  int block_rows_ = 0;

  std::vector<Row> rows_;  // strides in options order, then the keyframes row

  // Scatter subsample: slot i holds a vector; heap_ is a max-heap on (hash, index).
  struct SampleKey {
    uint64_t hash;
    int64_t index;
    int slot;
  };
  RowMajorMatrix sample_;
  std::vector<SampleKey> heap_;

  // Frozen at StartSecondPass.
  Eigen::VectorXd pass2_inv_sigma_;
  std::vector<double> scratch_;
};

}  // namespace lastcot
