#include "formats/urdf/kinematics.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <fstream>
#include <latch>
#include <limits>
#include <numbers>
#include <random>
#include <thread>

namespace lastcot {
namespace {

constexpr double kPi = std::numbers::pi;

std::string TestData(const std::string& name) {
  return std::string(LASTCOT_SOURCE_DIR) + "/formats/urdf/testdata/" + name;
}

KinematicChain LoadOrDie(const std::string& file, const std::string& base, const std::string& tip) {
  Result<KinematicChain> chain = KinematicChain::FromUrdfFile(TestData(file), base, tip);
  EXPECT_TRUE(chain.ok()) << chain.status().ToString();
  return std::move(chain).value();
}

KinematicChain Planar() { return LoadOrDie("planar_3link.urdf", "base_link", "tool"); }
KinematicChain Panda() { return LoadOrDie("panda_dh.urdf", "panda_link0", "panda_link8"); }

using Matrix4Rm = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
using Matrix3Rm = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
Eigen::Matrix4d ToEigen(const Mat4& m) { return Eigen::Map<const Matrix4Rm>(m.data()); }
Eigen::Matrix3d ToEigen3(const Mat3& m) { return Eigen::Map<const Matrix3Rm>(m.data()); }
Mat3 FromEigen3(const Eigen::Matrix3d& m) {
  Mat3 r;
  Eigen::Map<Matrix3Rm>(r.data()) = m;
  return r;
}

double MaxAbsDiff(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return (a - b).cwiseAbs().maxCoeff();
}

// Independent reference: Craig's modified DH, T_i = RotX(alpha) TransX(a) RotZ(theta) TransZ(d),
// multiplied as plain 4x4 matrices (no URDF, no KDL).
Eigen::Matrix4d ModifiedDh(double a, double d, double alpha, double theta) {
  Eigen::Matrix4d rot_x = Eigen::Matrix4d::Identity(), trans_x = Eigen::Matrix4d::Identity();
  Eigen::Matrix4d rot_z = Eigen::Matrix4d::Identity(), trans_z = Eigen::Matrix4d::Identity();
  rot_x.block<3, 3>(0, 0) = Eigen::AngleAxisd(alpha, Eigen::Vector3d::UnitX()).toRotationMatrix();
  trans_x(0, 3) = a;
  rot_z.block<3, 3>(0, 0) = Eigen::AngleAxisd(theta, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  trans_z(2, 3) = d;
  return rot_x * trans_x * rot_z * trans_z;
}

Eigen::Matrix4d PandaDhFlange(const std::vector<double>& q) {
  static const double kA[] = {0, 0, 0, 0.0825, -0.0825, 0, 0.088};
  static const double kD[] = {0.333, 0, 0.316, 0, 0.384, 0, 0};
  static const double kAlpha[] = {0, -kPi / 2, kPi / 2, kPi / 2, -kPi / 2, kPi / 2, kPi / 2};
  Eigen::Matrix4d t = Eigen::Matrix4d::Identity();
  for (int i = 0; i < 7; ++i) t = t * ModifiedDh(kA[i], kD[i], kAlpha[i], q[i]);
  return t * ModifiedDh(0, 0.107, 0, 0);  // flange
}

// ---------------------------------------------------------------------------------------------
// 1. Planar arm against the closed form.

TEST(PlanarArm, JointNamesAreMovableJointsInChainOrderAndFixedToolJointAddsNone) {
  KinematicChain arm = Planar();
  EXPECT_EQ(arm.num_joints(), 3);
  EXPECT_EQ(arm.joint_names(), (std::vector<std::string>{"joint1", "joint2", "joint3"}));
  EXPECT_EQ(arm.base_link(), "base_link");
  EXPECT_EQ(arm.tip_link(), "tool");

  // Stopping at link3 (before the fixed tool joint) gives the same joints.
  KinematicChain to_link3 = LoadOrDie("planar_3link.urdf", "base_link", "link3");
  EXPECT_EQ(to_link3.joint_names(), arm.joint_names());
}

TEST(PlanarArm, LimitsComeFromUrdfAndContinuousJointIsUnbounded) {
  KinematicChain arm = Planar();
  ASSERT_EQ(arm.limits().size(), 3u);
  EXPECT_EQ(arm.limits()[0], std::make_pair(-2.9, 2.9));
  EXPECT_EQ(arm.limits()[1], std::make_pair(-1.5, 1.5));
  EXPECT_EQ(arm.limits()[2].first, -std::numeric_limits<double>::infinity());
  EXPECT_EQ(arm.limits()[2].second, std::numeric_limits<double>::infinity());
}

TEST(PlanarArm, ForwardMatchesClosedFormForRandomConfigurations) {
  KinematicChain arm = Planar();
  const double lengths[] = {0.3, 0.25, 0.15};
  std::mt19937_64 rng(20261213);
  std::uniform_real_distribution<double> angle(-kPi, kPi);
  for (int trial = 0; trial < 500; ++trial) {
    std::vector<double> q = {angle(rng), angle(rng), 4 * angle(rng)};  // beyond limits: no clamp
    Result<Mat4> pose = arm.Forward(q);
    ASSERT_TRUE(pose.ok()) << pose.status().ToString();
    double x = 0, y = 0, theta = 0;
    for (int i = 0; i < 3; ++i) {
      theta += q[i];
      x += lengths[i] * std::cos(theta);
      y += lengths[i] * std::sin(theta);
    }
    Eigen::Matrix4d expected = Eigen::Matrix4d::Identity();
    expected.block<3, 3>(0, 0) =
        Eigen::AngleAxisd(theta, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    expected.block<3, 1>(0, 3) = Eigen::Vector3d(x, y, 0.05);
    EXPECT_LT(MaxAbsDiff(ToEigen(*pose), expected), 1e-12) << "trial " << trial;
  }
}

TEST(PlanarArm, ZeroConfigurationIsStretchedAlongX) {
  Result<Mat4> pose = Planar().Forward(std::vector<double>{0, 0, 0});
  ASSERT_TRUE(pose.ok());
  EXPECT_NEAR((*pose)[3], 0.7, 1e-15);
  EXPECT_NEAR((*pose)[7], 0.0, 1e-15);
  EXPECT_NEAR((*pose)[11], 0.05, 1e-15);
  EXPECT_EQ((*pose)[15], 1.0);
}

// ---------------------------------------------------------------------------------------------
// 2. Panda-like arm against an independent modified-DH product and known poses.

TEST(PandaArm, HasSevenJointsInOrderAndFrankaLimits) {
  KinematicChain panda = Panda();
  ASSERT_EQ(panda.num_joints(), 7);
  for (int i = 0; i < 7; ++i) {
    EXPECT_EQ(panda.joint_names()[i], "panda_joint" + std::to_string(i + 1));
  }
  EXPECT_EQ(panda.limits()[3], std::make_pair(-3.0718, -0.0698));
}

TEST(PandaArm, ForwardMatchesModifiedDhProductForRandomConfigurations) {
  KinematicChain panda = Panda();
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> angle(-kPi, kPi);
  for (int trial = 0; trial < 500; ++trial) {
    std::vector<double> q(7);
    for (double& v : q) v = angle(rng);
    Result<Mat4> pose = panda.Forward(q);
    ASSERT_TRUE(pose.ok()) << pose.status().ToString();
    EXPECT_LT(MaxAbsDiff(ToEigen(*pose), PandaDhFlange(q)), 1e-12) << "trial " << trial;
  }
}

TEST(PandaArm, ZeroConfigurationPutsFlangeAt0088_0_0926PointingDown) {
  Result<Mat4> pose = Panda().Forward(std::vector<double>(7, 0.0));
  ASSERT_TRUE(pose.ok());
  const Eigen::Matrix4d t = ToEigen(*pose);
  EXPECT_NEAR(t(0, 3), 0.088, 1e-12);
  EXPECT_NEAR(t(1, 3), 0.0, 1e-12);
  EXPECT_NEAR(t(2, 3), 0.926, 1e-12);  // 0.333 + 0.316 + 0.384 - 0.107
  // Tool z axis (third column) is base -z; tool x is base x.
  EXPECT_LT(MaxAbsDiff(t.block<3, 1>(0, 2), Eigen::Vector3d(0, 0, -1)), 1e-12);
  EXPECT_LT(MaxAbsDiff(t.block<3, 1>(0, 0), Eigen::Vector3d(1, 0, 0)), 1e-12);
}

TEST(PandaArm, ReadyPosePutsFlangeAt0307_0_0590PointingDown) {
  const std::vector<double> ready = {0, -kPi / 4, 0, -3 * kPi / 4, 0, kPi / 2, kPi / 4};
  Result<Mat4> pose = Panda().Forward(ready);
  ASSERT_TRUE(pose.ok());
  const Eigen::Matrix4d t = ToEigen(*pose);
  const Eigen::Matrix4d dh = PandaDhFlange(ready);
  EXPECT_LT(MaxAbsDiff(t, dh), 1e-12);
  // Hand check: with q1 = q3 = q5 = 0 the arm stays in the x-z plane. Joint 2 turns about +y by
  // -45 deg (upper arm leans back), joint 4 about -y by -135 deg (net +90 deg: forearm horizontal
  // along +x), joint 6 about -y by 90 deg (net 0: flange vertical again, pointing down). So
  //   x = -(0.316 - 0.0825) / sqrt2 + 0.384 + 0.088           = 0.306890
  //   z = 0.333 + (0.316 + 0.0825) / sqrt2 + 0.0825 - 0.107   = 0.590282
  const double s = 1 / std::sqrt(2.0);
  EXPECT_NEAR(t(0, 3), -(0.316 - 0.0825) * s + 0.384 + 0.088, 1e-12);
  EXPECT_NEAR(t(1, 3), 0.0, 1e-12);
  EXPECT_NEAR(t(2, 3), 0.333 + (0.316 + 0.0825) * s + 0.0825 - 0.107, 1e-12);
  EXPECT_NEAR(t(0, 3), 0.307, 1e-3);
  EXPECT_NEAR(t(2, 3), 0.590, 1e-3);
  EXPECT_LT(MaxAbsDiff(t.block<3, 1>(0, 2), Eigen::Vector3d(0, 0, -1)), 1e-12);
}

// ---------------------------------------------------------------------------------------------
// 3. Rotation conventions.

Eigen::Matrix3d Rx(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitX()).matrix(); }
Eigen::Matrix3d Ry(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).matrix(); }
Eigen::Matrix3d Rz(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitZ()).matrix(); }

TEST(EulerXyz, HandComputedExampleIsRollPitchYawOfRzRyRx) {
  const Mat3 r = FromEigen3(Rz(0.3) * Ry(-0.2) * Rx(0.1));
  const std::array<double, 3> rpy = EulerXyzFromRotation(r);
  EXPECT_NEAR(rpy[0], 0.1, 1e-14);
  EXPECT_NEAR(rpy[1], -0.2, 1e-14);
  EXPECT_NEAR(rpy[2], 0.3, 1e-14);
  // And the written-out matrix entries: R20 = -sin(pitch), R21 = cos(pitch) sin(roll).
  EXPECT_NEAR(r[6], -std::sin(-0.2), 1e-15);
  EXPECT_NEAR(r[7], std::cos(-0.2) * std::sin(0.1), 1e-15);
  EXPECT_LT(MaxAbsDiff(ToEigen3(RotationFromEulerXyz({0.1, -0.2, 0.3})), ToEigen3(r)), 1e-15);
}

TEST(EulerXyz, RandomRotationsRoundTripWithAnglesInRange) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> normal;
  for (int trial = 0; trial < 2000; ++trial) {
    Eigen::Quaterniond quat(normal(rng), normal(rng), normal(rng), normal(rng));
    quat.normalize();
    const Mat3 r = FromEigen3(quat.toRotationMatrix());
    const std::array<double, 3> rpy = EulerXyzFromRotation(r);
    EXPECT_LE(std::abs(rpy[0]), kPi);
    EXPECT_LE(std::abs(rpy[1]), kPi / 2);
    EXPECT_LE(std::abs(rpy[2]), kPi);
    EXPECT_LT(MaxAbsDiff(ToEigen3(RotationFromEulerXyz(rpy)), ToEigen3(r)), 1e-12);
    // Angles inside the principal ranges come back unchanged.
    const std::array<double, 3> again = EulerXyzFromRotation(RotationFromEulerXyz(rpy));
    EXPECT_NEAR(again[0], rpy[0], 1e-9);
    EXPECT_NEAR(again[1], rpy[1], 1e-9);
    EXPECT_NEAR(again[2], rpy[2], 1e-9);
  }
}

TEST(EulerXyz, GimbalLockReturnsYawZeroAndStillReproducesRotation) {
  for (double pitch : {kPi / 2, -kPi / 2}) {
    for (double roll : {0.0, 0.4, -1.2, 3.0}) {
      for (double yaw : {0.0, 0.7, -2.5}) {
        const Mat3 r = RotationFromEulerXyz({roll, pitch, yaw});
        const std::array<double, 3> rpy = EulerXyzFromRotation(r);
        EXPECT_EQ(rpy[2], 0.0);
        EXPECT_NEAR(rpy[1], pitch, 1e-12);
        EXPECT_LT(MaxAbsDiff(ToEigen3(RotationFromEulerXyz(rpy)), ToEigen3(r)), 1e-12)
            << "roll " << roll << " pitch " << pitch << " yaw " << yaw;
        // Only roll - yaw (pitch +pi/2) or roll + yaw (pitch -pi/2) is defined.
        const double defined = pitch > 0 ? roll - yaw : roll + yaw;
        EXPECT_NEAR(std::remainder(rpy[0] - defined, 2 * kPi), 0.0, 1e-12);
      }
    }
  }
}

TEST(AxisAngle, IdentityIsZeroVector) {
  const std::array<double, 3> v = AxisAngleFromRotation(FromEigen3(Eigen::Matrix3d::Identity()));
  EXPECT_EQ(v, (std::array<double, 3>{0, 0, 0}));
}

TEST(AxisAngle, NinetyDegreesAboutZ) {
  const std::array<double, 3> v = AxisAngleFromRotation(FromEigen3(Rz(kPi / 2)));
  EXPECT_NEAR(v[0], 0, 1e-15);
  EXPECT_NEAR(v[1], 0, 1e-15);
  EXPECT_NEAR(v[2], kPi / 2, 1e-15);
  const std::array<double, 3> minus = AxisAngleFromRotation(FromEigen3(Rz(-kPi / 2)));
  EXPECT_NEAR(minus[2], -kPi / 2, 1e-15);
}

TEST(AxisAngle, HalfTurnHasAnglePiAndReproducesRotation) {
  const Eigen::Vector3d axis = Eigen::Vector3d(1, -2, 0.5).normalized();
  const Mat3 r = FromEigen3(Eigen::AngleAxisd(kPi, axis).toRotationMatrix());
  const std::array<double, 3> v = AxisAngleFromRotation(r);
  const Eigen::Vector3d ve(v[0], v[1], v[2]);
  EXPECT_NEAR(ve.norm(), kPi, 1e-12);
  // +axis or -axis; the documented choice has its first non-negligible component positive.
  EXPECT_LT((ve / kPi - axis).norm(), 1e-12);
  const std::array<double, 3> flipped =
      AxisAngleFromRotation(FromEigen3(Eigen::AngleAxisd(kPi, -axis).toRotationMatrix()));
  EXPECT_EQ(flipped, v);  // the same rotation gives the same vector, whichever axis built it
  EXPECT_LT(MaxAbsDiff(ToEigen3(RotationFromAxisAngle(v)), ToEigen3(r)), 1e-12);
  // Half turns about -x, -z and (0, -1, 1): the sign rule applies to x, then y, then z.
  const std::array<double, 3> vx = AxisAngleFromRotation(FromEigen3(Rx(-kPi)));
  EXPECT_NEAR(vx[0], kPi, 1e-12);
  EXPECT_NEAR(vx[1], 0, 1e-12);
  EXPECT_NEAR(vx[2], 0, 1e-12);
  const std::array<double, 3> vz = AxisAngleFromRotation(FromEigen3(Rz(-kPi)));
  EXPECT_NEAR(vz[0], 0, 1e-12);
  EXPECT_NEAR(vz[1], 0, 1e-12);
  EXPECT_NEAR(vz[2], kPi, 1e-12);
  const Eigen::Vector3d yz = Eigen::Vector3d(0, -1, 1).normalized();
  const std::array<double, 3> vyz =
      AxisAngleFromRotation(FromEigen3(Eigen::AngleAxisd(kPi, yz).toRotationMatrix()));
  EXPECT_NEAR(vyz[0], 0, 1e-12);
  EXPECT_NEAR(vyz[1], kPi * -yz.y(), 1e-12);
  EXPECT_NEAR(vyz[2], kPi * -yz.z(), 1e-12);
}

TEST(AxisAngle, RandomRotationsRoundTripWithAngleAtMostPi) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> normal;
  for (int trial = 0; trial < 1000; ++trial) {
    Eigen::Quaterniond quat(normal(rng), normal(rng), normal(rng), normal(rng));
    quat.normalize();
    const Mat3 r = FromEigen3(quat.toRotationMatrix());
    const std::array<double, 3> v = AxisAngleFromRotation(r);
    EXPECT_LE(Eigen::Vector3d(v[0], v[1], v[2]).norm(), kPi + 1e-15);
    EXPECT_LT(MaxAbsDiff(ToEigen3(RotationFromAxisAngle(v)), ToEigen3(r)), 1e-12);
  }
}

// ---------------------------------------------------------------------------------------------
// 4. End-effector deltas.

TEST(EePoseDelta, BaseAndToolFramesOnAKnownPair) {
  // Tool at t: at (1, 0, 0) rotated 90 deg about base z (tool x = base y). At t+1: moved +0.1 along
  // base y and turned a further 0.2 rad about base z.
  const Mat4 pose0 = PoseFromRotationTranslation(FromEigen3(Rz(kPi / 2)), {1, 0, 0});
  const Mat4 pose1 = PoseFromRotationTranslation(FromEigen3(Rz(kPi / 2 + 0.2)), {1, 0.1, 0});

  const EePoseDelta base = ComputeEePoseDelta(pose0, pose1, DeltaFrame::kBase);
  EXPECT_NEAR(base.translation[0], 0.0, 1e-15);
  EXPECT_NEAR(base.translation[1], 0.1, 1e-15);
  EXPECT_NEAR(base.translation[2], 0.0, 1e-15);
  EXPECT_NEAR(base.rotation_euler_xyz[0], 0.0, 1e-15);
  EXPECT_NEAR(base.rotation_euler_xyz[1], 0.0, 1e-15);
  EXPECT_NEAR(base.rotation_euler_xyz[2], 0.2, 1e-15);

  // In the tool frame the same motion is +0.1 along tool x; rotation about z is the same.
  const EePoseDelta tool = ComputeEePoseDelta(pose0, pose1, DeltaFrame::kTool);
  EXPECT_NEAR(tool.translation[0], 0.1, 1e-15);
  EXPECT_NEAR(tool.translation[1], 0.0, 1e-15);
  EXPECT_NEAR(tool.translation[2], 0.0, 1e-15);
  EXPECT_NEAR(tool.rotation_euler_xyz[2], 0.2, 1e-15);

  const std::array<double, 6> flat = base.AsArray();
  EXPECT_EQ(flat[1], base.translation[1]);
  EXPECT_EQ(flat[5], base.rotation_euler_xyz[2]);
}

TEST(EePoseDelta, BaseAndToolRotationsDifferWhenToolIsTilted) {
  // Tool pointing down (Rx(pi): tool z = base -z, as the Panda flange). A turn about base z is a
  // turn about tool -z, and a move down in the base is +z in the tool frame.
  const Eigen::Matrix3d down = Rx(kPi);
  const Mat4 pose0 = PoseFromRotationTranslation(FromEigen3(down), {0.3, 0, 0.5});
  const Mat4 pose1 = PoseFromRotationTranslation(FromEigen3(Rz(0.25) * down), {0.3, 0, 0.4});
  const EePoseDelta base = ComputeEePoseDelta(pose0, pose1, DeltaFrame::kBase);
  const EePoseDelta tool = ComputeEePoseDelta(pose0, pose1, DeltaFrame::kTool);
  EXPECT_NEAR(base.rotation_euler_xyz[2], 0.25, 1e-14);
  EXPECT_NEAR(tool.rotation_euler_xyz[2], -0.25, 1e-14);
  EXPECT_NEAR(base.translation[2], -0.1, 1e-15);
  EXPECT_NEAR(tool.translation[2], 0.1, 1e-15);  // down in the base is +z of the tool
}

TEST(EePoseDelta, ComposingPose0WithTheDeltaGivesPose1InBothFrames) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> normal;
  auto random_pose = [&] {
    Eigen::Quaterniond quat(normal(rng), normal(rng), normal(rng), normal(rng));
    quat.normalize();
    return PoseFromRotationTranslation(FromEigen3(quat.toRotationMatrix()),
                                       {normal(rng), normal(rng), normal(rng)});
  };
  for (int trial = 0; trial < 200; ++trial) {
    const Mat4 pose0 = random_pose(), pose1 = random_pose();
    for (DeltaFrame frame : {DeltaFrame::kBase, DeltaFrame::kTool}) {
      const EePoseDelta d = ComputeEePoseDelta(pose0, pose1, frame);
      const Eigen::Matrix3d r0 = ToEigen3(RotationOfPose(pose0));
      const Eigen::Matrix3d r1 = ToEigen3(RotationOfPose(pose1));
      const Eigen::Matrix3d dr = ToEigen3(RotationFromEulerXyz(d.rotation_euler_xyz));
      const Eigen::Matrix3d composed =
          frame == DeltaFrame::kBase ? Eigen::Matrix3d(dr * r0) : Eigen::Matrix3d(r0 * dr);
      EXPECT_LT(MaxAbsDiff(composed, r1), 1e-12);
      EXPECT_LT(MaxAbsDiff(ToEigen(ApplyEePoseDelta(pose0, d, frame)), ToEigen(pose1)), 1e-12);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// 5. Bad input.

TEST(BadInput, NonexistentFileIsNotFoundAndNamesThePath) {
  Result<KinematicChain> r =
      KinematicChain::FromUrdfFile(TestData("no_such.urdf"), "base_link", "tool");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
  EXPECT_NE(r.status().message().find("no_such.urdf"), std::string::npos) << r.status().message();
}

TEST(BadInput, NonXmlFileIsInvalidDataAndNamesThePath) {
  Result<KinematicChain> r =
      KinematicChain::FromUrdfFile(TestData("not_xml.urdf"), "base_link", "tool");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("not_xml.urdf"), std::string::npos) << r.status().message();
  EXPECT_NE(r.status().message().find("XML"), std::string::npos) << r.status().message();
}

TEST(BadInput, XmlThatIsNotARobotIsRejected) {
  Result<KinematicChain> r =
      KinematicChain::FromUrdfString("<sdf><model/></sdf>", "a", "b", "model.sdf");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("model.sdf: not a URDF"), std::string::npos)
      << r.status().message();
}

TEST(BadInput, UrdfRejectedByUrdfdomCarriesItsReason) {
  // A revolute joint without <limit> is invalid URDF.
  const std::string xml = R"(<robot name="r"><link name="a"/><link name="b"/>
    <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>
    </robot>)";
  Result<KinematicChain> r = KinematicChain::FromUrdfString(xml, "a", "b", "inline.urdf");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("inline.urdf: urdfdom rejected"), std::string::npos)
      << r.status().message();
}

TEST(BadInput, MissingTipLinkIsNamedAndLinksAreListed) {
  Result<KinematicChain> r =
      KinematicChain::FromUrdfFile(TestData("planar_3link.urdf"), "base_link", "gripper");
  ASSERT_FALSE(r.ok());
  const std::string& m = r.status().message();
  EXPECT_NE(m.find("planar_3link.urdf"), std::string::npos) << m;
  EXPECT_NE(m.find("tip link 'gripper'"), std::string::npos) << m;
  EXPECT_NE(m.find("'link2'"), std::string::npos) << m;
}

TEST(BadInput, MissingBaseLinkIsNamed) {
  Result<KinematicChain> r =
      KinematicChain::FromUrdfFile(TestData("planar_3link.urdf"), "world", "tool");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("base link 'world'"), std::string::npos)
      << r.status().message();
}

TEST(BadInput, TipUpstreamOrOnASideBranchIsNotDownstream) {
  for (const auto& [base, tip] :
       {std::pair<std::string, std::string>{"link2", "link1"}, {"link1", "camera_link"}}) {
    Result<KinematicChain> r =
        KinematicChain::FromUrdfFile(TestData("planar_3link.urdf"), base, tip);
    ASSERT_FALSE(r.ok()) << base << " -> " << tip;
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
    EXPECT_NE(r.status().message().find("is not downstream of base link '" + base + "'"),
              std::string::npos)
        << r.status().message();
  }
}

TEST(BadInput, ChainOfOnlyFixedJointsIsRejected) {
  Result<KinematicChain> r =
      KinematicChain::FromUrdfFile(TestData("planar_3link.urdf"), "link3", "tool");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("no movable joint"), std::string::npos)
      << r.status().message();
}

TEST(BadInput, FloatingJointOnTheChainIsRejected) {
  const std::string xml = R"(<robot name="r"><link name="world"/><link name="a"/><link name="b"/>
    <joint name="float" type="floating"><parent link="world"/><child link="a"/></joint>
    <joint name="j" type="continuous"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>
    </robot>)";
  Result<KinematicChain> r = KinematicChain::FromUrdfString(xml, "world", "b", "float.urdf");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("'float'"), std::string::npos) << r.status().message();
  // Starting below the floating joint is fine.
  EXPECT_TRUE(KinematicChain::FromUrdfString(xml, "a", "b", "float.urdf").ok());
}

TEST(BadInput, WrongNumberOfJointValuesIsInvalidArgument) {
  KinematicChain arm = Planar();
  for (size_t n : {0u, 2u, 4u}) {
    Result<Mat4> r = arm.Forward(std::vector<double>(n, 0.0));
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find("got " + std::to_string(n)), std::string::npos)
        << r.status().message();
  }
}

TEST(BadInput, NonFiniteJointValueIsInvalidArgumentNamingTheJoint) {
  KinematicChain arm = Planar();
  for (double bad : {std::nan(""), std::numeric_limits<double>::infinity()}) {
    Result<Mat4> r = arm.Forward(std::vector<double>{0.1, bad, 0.2});
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find("'joint2'"), std::string::npos) << r.status().message();
  }
}

// ---------------------------------------------------------------------------------------------
// 6. Concurrency.

TEST(Concurrency, ForwardFromTwoThreadsOnTheSameChainGivesIdenticalResults) {
  const KinematicChain panda = Panda();
  std::mt19937_64 rng(99);
  std::uniform_real_distribution<double> angle(-kPi, kPi);
  std::vector<std::vector<double>> configs(64, std::vector<double>(7));
  for (auto& q : configs) {
    for (double& v : q) v = angle(rng);
  }
  std::vector<Mat4> serial;
  for (const auto& q : configs) serial.push_back(*panda.Forward(q));
  // Both threads hammer the same chain, one walking the configurations forwards and one backwards,
  // so they mostly evaluate different q at the same time: per-joint state cached inside KDL (which
  // once gave wrong poses here, see Forward()) shows up as a mismatch with the serial results.
  std::latch start(2);  // both threads begin together, so their work overlaps
  auto run = [&](bool reversed, int* mismatches) {
    start.arrive_and_wait();
    for (int round = 0; round < 1000; ++round) {
      for (size_t k = 0; k < configs.size(); ++k) {
        const size_t i = reversed ? configs.size() - 1 - k : k;
        Result<Mat4> pose = panda.Forward(configs[i]);
        if (!pose.ok() || *pose != serial[i]) ++*mismatches;  // bitwise comparison
      }
    }
  };
  int mismatches_a = 0, mismatches_b = 0;
  std::thread ta(run, false, &mismatches_a), tb(run, true, &mismatches_b);
  ta.join();
  tb.join();
  EXPECT_EQ(mismatches_a, 0);
  EXPECT_EQ(mismatches_b, 0);
}

// A chain copy shares its immutable KDL chain and behaves identically.
TEST(Concurrency, CopiedChainGivesTheSameResult) {
  const KinematicChain panda = Panda();
  const KinematicChain copy = panda;  // NOLINT(performance-unnecessary-copy-initialization)
  const std::vector<double> q = {0.1, -0.2, 0.3, -1.4, 0.5, 1.6, -0.7};
  EXPECT_EQ(*panda.Forward(q), *copy.Forward(q));
}

}  // namespace
}  // namespace lastcot
