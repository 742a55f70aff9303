// Geometry checks shared by every reader and stage that handles camera poses.
#pragma once

#include "pipeline/episode.h"
#include "pipeline/status.h"

namespace lastcot {

// True rigid transform: finite, last row exactly 0 0 0 1, R^T R = I within `tol` (no scale or
// shear), det R > 0 (no reflection). The message says which property fails
// ("is not a rigid transform: ..."); callers prefix what the matrix is.
Status CheckRigid(const Mat4& T, double tol = 1e-6);

}  // namespace lastcot
