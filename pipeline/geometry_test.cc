#include "pipeline/geometry.h"

#include <gtest/gtest.h>

#include <cmath>

namespace lastcot {
namespace {

constexpr double kPi = M_PI;

// R = Rz(yaw) Ry(pitch) Rx(roll) written out element by element (the textbook product, not
// RotationFromEulerXyz), as a 4x4 pose with translation t.
Mat4 HandPose(double roll, double pitch, double yaw, std::array<double, 3> t) {
  const double cr = std::cos(roll), sr = std::sin(roll);
  const double cp = std::cos(pitch), sp = std::sin(pitch);
  const double cy = std::cos(yaw), sy = std::sin(yaw);
  return {cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, t[0],
          sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, t[1],
          -sp,     cp * sr,                cp * cr,                t[2],
          0,       0,                      0,                      1};
}

void ExpectState(const std::array<double, 6>& got, const std::array<double, 6>& want) {
  for (int i = 0; i < 6; ++i) EXPECT_NEAR(got[i], want[i], 1e-12) << "column " << i;
}

TEST(PoseToLast0State, MatrixHandComputedWithWrap) {
  // roll 0.3, pitch -0.4, yaw 2.5: pitch wraps to 2 pi - 0.4; the others are in [0, 2 pi).
  const Mat4 m = HandPose(0.3, -0.4, 2.5, {1.0, -2.0, 0.5});
  Result<std::array<double, 6>> s = PoseToLast0State(m.data(), PoseLayout::kMatrix);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  ExpectState(*s, {1.0, -2.0, 0.5, 0.3, 2 * kPi - 0.4, 2.5});
  // A quarter turn about -z: yaw -pi/2 -> 3 pi / 2.
  s = PoseToLast0State(HandPose(0, 0, -kPi / 2, {0, 0, 0}).data(), PoseLayout::kMatrix);
  ASSERT_TRUE(s.ok());
  ExpectState(*s, {0, 0, 0, 0, 0, 1.5 * kPi});
}

TEST(PoseToLast0State, QuaternionOrdersHandComputed) {
  // Rotation by -pi/2 about z: q = (x, y, z, w) = (0, 0, -sin(pi/4), cos(pi/4)).
  const double s45 = std::sqrt(0.5);
  const double xyzw[7] = {0.1, 0.2, 0.3, 0, 0, -s45, s45};
  const double wxyz[7] = {0.1, 0.2, 0.3, s45, 0, 0, -s45};
  const std::array<double, 6> want = {0.1, 0.2, 0.3, 0, 0, 1.5 * kPi};
  Result<std::array<double, 6>> a = PoseToLast0State(xyzw, PoseLayout::kPosQuatXyzw);
  Result<std::array<double, 6>> b = PoseToLast0State(wxyz, PoseLayout::kPosQuatWxyz);
  ASSERT_TRUE(a.ok() && b.ok());
  ExpectState(*a, want);
  ExpectState(*b, want);
  // The order matters: the xyzw numbers read as wxyz are another rotation (w = 0: a half turn
  // about (0, -s45, s45)), never silently the same one.
  Result<std::array<double, 6>> wrong = PoseToLast0State(xyzw, PoseLayout::kPosQuatWxyz);
  ASSERT_TRUE(wrong.ok());
  EXPECT_GT(std::abs(wrong->at(5) - want[5]) + std::abs(wrong->at(3) - want[3]), 0.5);

  // roll 0.3 about x alone: q = (sin 0.15, 0, 0, cos 0.15); a non-unit quaternion is normalised.
  const double q[7] = {0, 0, 0, 2 * std::sin(0.15), 0, 0, 2 * std::cos(0.15)};
  a = PoseToLast0State(q, PoseLayout::kPosQuatXyzw);
  ASSERT_TRUE(a.ok());
  ExpectState(*a, {0, 0, 0, 0.3, 0, 0});
}

TEST(PoseToLast0State, MatrixAndQuaternionAgree) {
  // The same rotation as a matrix and as its quaternion (w first) give the same angles.
  const double roll = -1.2, pitch = 0.7, yaw = -2.9;
  const Mat4 m = HandPose(roll, pitch, yaw, {0, 0, 0});
  const double cr = std::cos(roll / 2), sr = std::sin(roll / 2), cp = std::cos(pitch / 2),
               sp = std::sin(pitch / 2), cy = std::cos(yaw / 2), sy = std::sin(yaw / 2);
  // q = qz(yaw) * qy(pitch) * qx(roll).
  const double wxyz[7] = {0, 0, 0, cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                          cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr};
  Result<std::array<double, 6>> a = PoseToLast0State(m.data(), PoseLayout::kMatrix);
  Result<std::array<double, 6>> b = PoseToLast0State(wxyz, PoseLayout::kPosQuatWxyz);
  ASSERT_TRUE(a.ok() && b.ok());
  ExpectState(*a, {0, 0, 0, 2 * kPi + roll, pitch, 2 * kPi + yaw});
  ExpectState(*b, *a);
}

TEST(PoseToLast0State, NonFiniteGivesNansAndBadPosesAreErrors) {
  double q[7] = {0, 0, 0, 0, 0, 0, std::nan("")};
  Result<std::array<double, 6>> s = PoseToLast0State(q, PoseLayout::kPosQuatXyzw);
  ASSERT_TRUE(s.ok());
  for (double v : *s) EXPECT_TRUE(std::isnan(v));
  q[6] = 0;
  s = PoseToLast0State(q, PoseLayout::kPosQuatXyzw);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("quaternion is zero"), std::string::npos);
  Mat4 scaled = HandPose(0.1, 0.2, 0.3, {0, 0, 0});
  for (int i : {0, 4, 8}) scaled[i] *= 2;
  s = PoseToLast0State(scaled.data(), PoseLayout::kMatrix);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("not a rigid transform"), std::string::npos);
}

TEST(PoseLayout, ParsesTheFourNamesAndRejectsOthers) {
  for (const char* n : {"none", "matrix", "pos_quat_xyzw", "pos_quat_wxyz"}) {
    Result<PoseLayout> l = ParsePoseLayout(n, "state[0].pose");
    ASSERT_TRUE(l.ok()) << n;
    EXPECT_STREQ(PoseLayoutName(*l), n);
  }
  Result<PoseLayout> bad = ParsePoseLayout("quat", "state[0].pose");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("state[0].pose: 'quat' is not one of"), std::string::npos);
  EXPECT_EQ(PoseLayoutWidth(PoseLayout::kMatrix), 16);
  EXPECT_EQ(PoseLayoutWidth(PoseLayout::kPosQuatWxyz), 7);
}

}  // namespace
}  // namespace lastcot
