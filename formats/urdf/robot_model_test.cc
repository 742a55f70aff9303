#include "formats/urdf/robot_model.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <numbers>
#include <thread>

#include "formats/urdf/kinematics.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
constexpr double kPi = std::numbers::pi;

const fs::path kRobots = fs::path(LASTCOT_SHARED_DATA) / "robots";
const std::string kPandaUrdf = (kRobots / "panda/panda.urdf").string();
const std::string kWx250sUrdf = (kRobots / "wx250s/wx250s.urdf").string();

#define SKIP_WITHOUT_ROBOTS()                                                          \
  do {                                                                                 \
    if (!fs::exists(kPandaUrdf) || !fs::exists(kWx250sUrdf)) {                         \
      GTEST_SKIP() << kRobots                                                          \
                   << " (panda/panda.urdf, wx250s/wx250s.urdf) is absent (the shared " \
                      "data set is not on this machine)";                              \
    }                                                                                  \
  } while (0)

using Matrix4Rm = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;
Eigen::Matrix4d ToEigen(const Mat4& m) { return Eigen::Map<const Matrix4Rm>(m.data()); }
double MaxAbsDiff(const Mat4& a, const Mat4& b) {
  return (ToEigen(a) - ToEigen(b)).cwiseAbs().maxCoeff();
}

RobotModel LoadOrDie(const std::string& path, const std::string& base) {
  Result<RobotModel> model = RobotModel::FromUrdfFile(path, base);
  EXPECT_TRUE(model.ok()) << model.status().ToString();
  if (!model.ok()) std::abort();
  return std::move(model).value();
}

const RobotLinkGeometry* FindLink(const RobotModel& model, const std::string& name) {
  for (const RobotLinkGeometry& g : model.links()) {
    if (g.link == name) return &g;
  }
  return nullptr;
}

struct Box3 {
  Eigen::Vector3d min = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector3d max = -min;
  void Add(const Eigen::Vector3d& p) {
    min = min.cwiseMin(p);
    max = max.cwiseMax(p);
  }
  Eigen::Vector3d extent() const { return max - min; }
};

Box3 BoundsOf(const TriangleMesh& mesh, const Eigen::Matrix4d& t = Eigen::Matrix4d::Identity()) {
  Box3 b;
  for (const auto& v : mesh.vertices) b.Add((t * Eigen::Vector4d(v[0], v[1], v[2], 1)).head<3>());
  return b;
}

Eigen::Vector3d V(const std::array<double, 3>& a) { return {a[0], a[1], a[2]}; }

double AreaOf(const TriangleMesh& mesh) {
  double area = 0;
  for (const auto& t : mesh.triangles) {
    area += 0.5 * (V(mesh.vertices[t[1]]) - V(mesh.vertices[t[0]]))
                      .cross(V(mesh.vertices[t[2]]) - V(mesh.vertices[t[0]]))
                      .norm();
  }
  return area;
}

// Positive for a closed mesh whose triangles are counter-clockwise seen from outside.
double SignedVolumeOf(const TriangleMesh& mesh) {
  double vol = 0;
  for (const auto& t : mesh.triangles) {
    vol += V(mesh.vertices[t[0]]).dot(V(mesh.vertices[t[1]]).cross(V(mesh.vertices[t[2]]))) / 6;
  }
  return vol;
}

// A scratch folder for URDFs and meshes written by a test; removed at the end.
class TempDir {
 public:
  TempDir() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = fs::temp_directory_path() /
            ("robot_model_test_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  const fs::path& path() const { return path_; }
  // Writes `text` to path()/rel (creating folders) and returns the full path.
  std::string Write(const std::string& rel, const std::string& text) const {
    const fs::path p = path_ / rel;
    fs::create_directories(p.parent_path());
    std::ofstream(p, std::ios::binary) << text;
    return p.string();
  }

 private:
  fs::path path_;
};

// An axis-aligned cube of side `side` centred at the origin, as OBJ quads (counter-clockwise seen
// from outside), so that assimp's Triangulate has work to do.
std::string CubeObj(double side) {
  std::string obj;
  for (int i = 0; i < 8; ++i) {
    obj += "v " + std::to_string((i & 1 ? 0.5 : -0.5) * side) + " " +
           std::to_string((i & 2 ? 0.5 : -0.5) * side) + " " +
           std::to_string((i & 4 ? 0.5 : -0.5) * side) + "\n";
  }
  obj += "f 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n";
  return obj;
}

std::string Urdf(const std::string& body) {
  return "<?xml version=\"1.0\"?>\n<robot name=\"test\">\n" + body + "</robot>\n";
}

std::string MeshLink(const std::string& link, const std::string& filename,
                     const std::string& extra = "") {
  return "<link name=\"" + link + "\"><visual><geometry><mesh filename=\"" + filename + "\"" +
         extra + "/></geometry></visual></link>\n";
}

std::string Joint(const std::string& name, const std::string& type, const std::string& parent,
                  const std::string& child, const std::string& extra = "") {
  return "<joint name=\"" + name + "\" type=\"" + type + "\"><parent link=\"" + parent +
         "\"/><child link=\"" + child + "\"/>" + extra + "</joint>\n";
}

// Panda q in RobotModel order: the arm's 7 joints, then the finger opening.
std::vector<double> PandaQ(const std::vector<double>& arm, double finger) {
  std::vector<double> q = arm;
  q.push_back(finger);
  return q;
}
const std::vector<double> kReady = {0, -kPi / 4, 0, -3 * kPi / 4, 0, kPi / 2, kPi / 4};

// ---------------------------------------------------------------------------------------------
// Panda (shared data)

TEST(RobotModelPanda, LinkPoseOfTheFlangeIsKinematicChainForward) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  Result<KinematicChain> chain =
      KinematicChain::FromUrdfFile(kPandaUrdf, "panda_link0", "panda_link8");
  ASSERT_TRUE(chain.ok()) << chain.status().ToString();
  ASSERT_EQ(model.joint_names().size(), 8u);
  for (int i = 0; i < 7; ++i) EXPECT_EQ(model.joint_names()[i], chain->joint_names()[i]);
  std::vector<std::vector<double>> arms = {std::vector<double>(7, 0.0), kReady};
  uint64_t state = 12345;  // an LCG, so that the configurations are the same everywhere
  for (int k = 0; k < 20; ++k) {
    std::vector<double> q;
    for (int i = 0; i < 7; ++i) {
      state = state * 6364136223846793005ull + 1442695040888963407ull;
      const auto [lo, hi] = chain->limits()[i];
      q.push_back(lo + (hi - lo) * static_cast<double>(state >> 11) * 0x1.0p-53);
    }
    arms.push_back(q);
  }
  for (const auto& arm : arms) {
    Result<Mat4> expected = chain->Forward(arm);
    ASSERT_TRUE(expected.ok());
    for (double finger : {0.0, 0.04}) {
      Result<Mat4> got = model.LinkPose(PandaQ(arm, finger), "panda_link8");
      ASSERT_TRUE(got.ok()) << got.status().ToString();
      EXPECT_LT(MaxAbsDiff(*got, *expected), 1e-12);
    }
  }
}

TEST(RobotModelPanda, FlangeAndTcpAtTheReadmePoses) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  // README: at q = 0 the flange is at (0.088, 0, 0.926), z down; the TCP 0.1034 m further.
  Result<Mat4> flange = model.LinkPose(PandaQ(std::vector<double>(7, 0.0), 0), "panda_link8");
  ASSERT_TRUE(flange.ok());
  EXPECT_NEAR((*flange)[3], 0.088, 1e-12);
  EXPECT_NEAR((*flange)[7], 0.0, 1e-12);
  EXPECT_NEAR((*flange)[11], 0.926, 1e-12);
  EXPECT_NEAR((*flange)[10], -1.0, 1e-12);
  Result<Mat4> tcp = model.LinkPose(PandaQ(std::vector<double>(7, 0.0), 0), "panda_hand_tcp");
  ASSERT_TRUE(tcp.ok());
  EXPECT_NEAR((*tcp)[3], 0.088, 1e-12);
  EXPECT_NEAR((*tcp)[11], 0.8226, 1e-12);
  // README: the ready pose, flange (0.30689, 0, 0.59028), TCP (0.30689, 0, 0.48688), R =
  // diag(1,-1,-1).
  Result<Mat4> ready_flange = model.LinkPose(PandaQ(kReady, 0.02), "panda_link8");
  Result<Mat4> ready_tcp = model.LinkPose(PandaQ(kReady, 0.02), "panda_hand_tcp");
  ASSERT_TRUE(ready_flange.ok() && ready_tcp.ok());
  EXPECT_NEAR((*ready_flange)[3], 0.30689, 1e-5);
  EXPECT_NEAR((*ready_flange)[11], 0.59028, 1e-5);
  const Mat4 expected_tcp = {1, 0, 0, 0.30689, 0, -1, 0, 0, 0, 0, -1, 0.48688, 0, 0, 0, 1};
  EXPECT_LT(MaxAbsDiff(*ready_tcp, expected_tcp), 1e-5);
  // The base link itself.
  Result<Mat4> base = model.LinkPose(PandaQ(kReady, 0), "panda_link0");
  ASSERT_TRUE(base.ok());
  EXPECT_EQ(*base, (Mat4{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}));
}

TEST(RobotModelPanda, JointsLinksAndTheFingerMimic) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  EXPECT_EQ(model.base_link(), "panda_link0");
  EXPECT_EQ(model.source(), kPandaUrdf);
  const std::vector<std::string> joints = {"panda_joint1", "panda_joint2",       "panda_joint3",
                                           "panda_joint4", "panda_joint5",       "panda_joint6",
                                           "panda_joint7", "panda_finger_joint1"};
  EXPECT_EQ(model.joint_names(), joints);
  ASSERT_EQ(model.limits().size(), 8u);
  EXPECT_DOUBLE_EQ(model.limits()[3].first, -3.0718);
  EXPECT_DOUBLE_EQ(model.limits()[3].second, -0.0698);
  EXPECT_EQ(model.limits()[7], std::make_pair(0.0, 0.04));
  std::vector<std::string> names;
  for (const auto& g : model.links()) names.push_back(g.link);
  const std::vector<std::string> expected_links = {"panda_hand",  "panda_leftfinger", "panda_link0",
                                                   "panda_link1", "panda_link2",      "panda_link3",
                                                   "panda_link4", "panda_link5",      "panda_link6",
                                                   "panda_link7", "panda_rightfinger"};
  EXPECT_EQ(names, expected_links);

  // The fingers move apart along +-y of the hand, 0.0584 m out along its z; joint2 follows joint1.
  for (double d : {0.0, 0.013, 0.04}) {
    const std::vector<double> q = PandaQ(kReady, d);
    Result<Mat4> hand = model.LinkPose(q, "panda_hand");
    Result<Mat4> left = model.LinkPose(q, "panda_leftfinger");
    Result<Mat4> right = model.LinkPose(q, "panda_rightfinger");
    ASSERT_TRUE(hand.ok() && left.ok() && right.ok());
    const Eigen::Matrix4d hand_inv = ToEigen(*hand).inverse();
    const Eigen::Matrix4d hand_from_left = hand_inv * ToEigen(*left);
    const Eigen::Matrix4d hand_from_right = hand_inv * ToEigen(*right);
    EXPECT_LT((hand_from_left.col(3).head<3>() - Eigen::Vector3d(0, d, 0.0584)).norm(), 1e-12);
    EXPECT_LT((hand_from_right.col(3).head<3>() - Eigen::Vector3d(0, -d, 0.0584)).norm(), 1e-12);
    EXPECT_LT((hand_from_left.topLeftCorner<3, 3>() - Eigen::Matrix3d::Identity()).norm(), 1e-12);
    EXPECT_LT((hand_from_right.topLeftCorner<3, 3>() - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  }

  // LinkPoses: one pose per links() entry, each LinkPose's.
  const std::vector<double> q = PandaQ(kReady, 0.03);
  Result<std::vector<Mat4>> poses = model.LinkPoses(q);
  ASSERT_TRUE(poses.ok());
  ASSERT_EQ(poses->size(), model.links().size());
  for (size_t i = 0; i < poses->size(); ++i) {
    Result<Mat4> one = model.LinkPose(q, model.links()[i].link);
    ASSERT_TRUE(one.ok());
    EXPECT_EQ((*poses)[i], *one) << model.links()[i].link;
  }
}

// Expected link-frame boxes, triangle counts and areas measured independently of assimp with
// formats/urdf/testdata/mesh_stats.py (xml.etree reads the .dae's <float_array>, <p> and node
// <matrix>; the up-axis is not applied), e.g.
//   /usr/bin/python3 formats/urdf/testdata/mesh_stats.py
//   ../shared/data/robots/panda/meshes/visual/link1.dae
// and for panda_rightfinger (visual origin rpy 0 0 pi) with --rpy 0 0 3.141592653589793.
struct ExpectedMesh {
  const char* link;
  size_t triangles;
  Eigen::Vector3d min, max;
  double area;  // m^2
};
const ExpectedMesh kPandaMeshes[] = {
    {"panda_link0", 20483, {-0.154086, -0.094596, 0.0}, {0.071544, 0.094573, 0.14}, 0.13820955},
    {"panda_link1",
     12516,
     {-0.055015, -0.129392, -0.192},
     {0.055001, 0.055014, 0.055002},
     0.10808197},
    {"panda_link2",
     12716,
     {-0.05503, -0.194, -0.055001},
     {0.055003, 0.055024, 0.129392},
     0.10878006},
    {"panda_link3",
     14233,
     {-0.055013, -0.055006, -0.121},
     {0.137498, 0.111057, 0.055002},
     0.10936580},
    {"panda_link4", 14621, {-0.137509, -0.055, -0.054995}, {0.054998, 0.124, 0.111058}, 0.11040674},
    {"panda_link5",
     18327,
     {-0.055007, -0.054995, -0.259},
     {0.054989, 0.129935, 0.052199},
     0.13218946},
    {"panda_link6",
     21620,
     {-0.047904, -0.0512, -0.04399},
     {0.132021, 0.081663, 0.056254},
     0.09984965},
    {"panda_link7", 12082, {-0.044026, -0.044023, 0.052}, {0.081307, 0.081274, 0.1068}, 0.04169266},
    {"panda_hand", 7078, {-0.03152, -0.103946, -0.025946}, {0.031525, 0.10057, 0.066}, 0.06006418},
    {"panda_leftfinger",
     624,
     {-0.010501, -0.000084, 0.000133},
     {0.010502, 0.026345, 0.0539},
     0.00679197},
    {"panda_rightfinger",
     624,
     {-0.010502, -0.026345, 0.000133},
     {0.010501, 0.000084, 0.0539},
     0.00679197},
};

TEST(RobotModelPanda, MeshesMatchAnIndependentColladaReading) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  for (const ExpectedMesh& e : kPandaMeshes) {
    SCOPED_TRACE(e.link);
    const RobotLinkGeometry* g = FindLink(model, e.link);
    ASSERT_NE(g, nullptr);
    EXPECT_EQ(g->mesh.triangles.size(), e.triangles);
    const Box3 b = BoundsOf(g->mesh);
    // 1e-6: the printed precision (assimp reads the floats in single precision, ~1e-8 m here).
    EXPECT_LT((b.min - e.min).cwiseAbs().maxCoeff(), 1.01e-6) << b.min.transpose();
    EXPECT_LT((b.max - e.max).cwiseAbs().maxCoeff(), 1.01e-6) << b.max.transpose();
    EXPECT_NEAR(AreaOf(g->mesh), e.area, 1e-5 * e.area);
    for (const auto& t : g->mesh.triangles) {
      for (int32_t i : t) ASSERT_TRUE(i >= 0 && static_cast<size_t>(i) < g->mesh.vertices.size());
    }
  }
  // The things a rotated or unscaled import would break: link0's base sits on z = 0, and link1's
  // long axis is z (with the Collada Z_UP -> Y_UP rotation it would be y, and z would be -y).
  const Box3 link0 = BoundsOf(FindLink(model, "panda_link0")->mesh);
  EXPECT_NEAR(link0.min.z(), 0.0, 1e-6);
  const Eigen::Vector3d link1 = BoundsOf(FindLink(model, "panda_link1")->mesh).extent();
  EXPECT_GT(link1.z(), link1.y() + 0.05);
  EXPECT_GT(link1.z(), link1.x() + 0.05);
}

TEST(RobotModelPanda, ArmAtZeroStandsOnTheFloor) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  Result<std::vector<Mat4>> poses = model.LinkPoses(PandaQ(std::vector<double>(7, 0.0), 0.04));
  ASSERT_TRUE(poses.ok());
  Box3 all;
  for (size_t i = 0; i < poses->size(); ++i) {
    const Box3 b = BoundsOf(model.links()[i].mesh, ToEigen((*poses)[i]));
    all.Add(b.min);
    all.Add(b.max);
  }
  // Upright at q = 0: link0's base on the floor; the top is link6's +y side (link6's frame is at
  // z = 0.333 + 0.316 + 0.384 = 1.033 with its y axis up, panda_joint6's rpy pi/2 from link5),
  // whose mesh reaches y = 0.081663 (kPandaMeshes).
  EXPECT_NEAR(all.min.z(), 0.0, 1e-6);
  EXPECT_NEAR(all.max.z(), 1.033 + 0.081663, 1.01e-6);
}

TEST(RobotModelPanda, SubtreeBelowAnotherBaseLink) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel full = LoadOrDie(kPandaUrdf, "panda_link0");
  const RobotModel sub = LoadOrDie(kPandaUrdf, "panda_link4");
  const std::vector<std::string> joints = {"panda_joint5", "panda_joint6", "panda_joint7",
                                           "panda_finger_joint1"};
  EXPECT_EQ(sub.joint_names(), joints);
  std::vector<std::string> names;
  for (const auto& g : sub.links()) names.push_back(g.link);
  const std::vector<std::string> expected = {"panda_hand",       "panda_leftfinger", "panda_link4",
                                             "panda_link5",      "panda_link6",      "panda_link7",
                                             "panda_rightfinger"};
  EXPECT_EQ(names, expected);
  const std::vector<double> q = PandaQ(kReady, 0.01);
  const std::vector<double> q_sub = {q[4], q[5], q[6], q[7]};
  for (const char* link : {"panda_link8", "panda_rightfinger"}) {
    Result<Mat4> base_from_4 = full.LinkPose(q, "panda_link4");
    Result<Mat4> base_from_link = full.LinkPose(q, link);
    Result<Mat4> got = sub.LinkPose(q_sub, link);
    ASSERT_TRUE(base_from_4.ok() && base_from_link.ok() && got.ok());
    const Eigen::Matrix4d expected_pose =
        ToEigen(*base_from_4).inverse() * ToEigen(*base_from_link);
    EXPECT_LT((ToEigen(*got) - expected_pose).cwiseAbs().maxCoeff(), 1e-12) << link;
  }
  Result<Mat4> above = sub.LinkPose(q_sub, "panda_link0");
  ASSERT_FALSE(above.ok());
  EXPECT_EQ(above.status().code(), StatusCode::kNotFound);
  EXPECT_NE(above.status().message().find("'panda_link0'"), std::string::npos);
  EXPECT_NE(above.status().message().find("'panda_link4'"), std::string::npos);
}

TEST(RobotModelPanda, ConcurrentPosesEqualSerialOnes) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  std::vector<std::vector<double>> qs;
  for (int k = 0; k < 64; ++k) {
    std::vector<double> q = PandaQ(kReady, 0.0005 * k);
    for (int i = 0; i < 7; ++i) q[i] += 0.01 * k * (i % 2 ? 1 : -1);
    qs.push_back(q);
  }
  std::vector<std::vector<Mat4>> serial;
  for (const auto& q : qs) serial.push_back(*model.LinkPoses(q));
  std::vector<int> mismatches(8, 0);
  std::vector<std::thread> threads;
  for (int t = 0; t < 8; ++t) {
    threads.emplace_back([&, t] {
      const RobotModel copy = model;  // copies share the segments
      for (int rep = 0; rep < 20; ++rep) {
        for (size_t k = 0; k < qs.size(); ++k) {
          const size_t i = (k + t * 7) % qs.size();
          Result<std::vector<Mat4>> poses = (t % 2 ? copy : model).LinkPoses(qs[i]);
          if (!poses.ok() || *poses != serial[i]) ++mismatches[t];
        }
      }
    });
  }
  for (auto& th : threads) th.join();
  for (int t = 0; t < 8; ++t) EXPECT_EQ(mismatches[t], 0) << "thread " << t;
}

// Loads run concurrently (with KinematicChain parses, which share urdfdom's console_bridge capture)
// and give the same model.
TEST(RobotModelWx250s, ConcurrentLoadsAgree) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel reference = LoadOrDie(kWx250sUrdf, "wx250s/base_link");
  std::vector<int> failures(6, 0);
  std::vector<std::thread> threads;
  for (int t = 0; t < 6; ++t) {
    threads.emplace_back([&, t] {
      for (int rep = 0; rep < 5; ++rep) {
        if (t % 2) {
          if (!KinematicChain::FromUrdfFile(kWx250sUrdf, "wx250s/base_link", "wx250s/ee_arm_link")
                   .ok()) {
            ++failures[t];
          }
          continue;
        }
        Result<RobotModel> m = RobotModel::FromUrdfFile(kWx250sUrdf, "wx250s/base_link");
        if (!m.ok() || m->links().size() != reference.links().size()) {
          ++failures[t];
          continue;
        }
        for (size_t i = 0; i < m->links().size(); ++i) {
          if (m->links()[i].mesh.vertices != reference.links()[i].mesh.vertices ||
              m->links()[i].mesh.triangles != reference.links()[i].mesh.triangles) {
            ++failures[t];
          }
        }
      }
    });
  }
  for (auto& th : threads) th.join();
  for (int t = 0; t < 6; ++t) EXPECT_EQ(failures[t], 0) << "thread " << t;
}

TEST(RobotModelPanda, LoadingIsDeterministic) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel a = LoadOrDie(kPandaUrdf, "panda_link0");
  const RobotModel b = LoadOrDie(kPandaUrdf, "panda_link0");
  ASSERT_EQ(a.links().size(), b.links().size());
  for (size_t i = 0; i < a.links().size(); ++i) {
    EXPECT_EQ(a.links()[i].mesh.vertices, b.links()[i].mesh.vertices);
    EXPECT_EQ(a.links()[i].mesh.triangles, b.links()[i].mesh.triangles);
  }
}

// ---------------------------------------------------------------------------------------------
// WidowX 250 6-DoF (shared data)

TEST(RobotModelWx250s, JointsLinksScaleAndGripper) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kWx250sUrdf, "wx250s/base_link");
  const std::vector<std::string> joints = {"waist",       "shoulder",     "elbow",   "forearm_roll",
                                           "wrist_angle", "wrist_rotate", "gripper", "left_finger"};
  EXPECT_EQ(model.joint_names(), joints);
  constexpr double kInf = std::numeric_limits<double>::infinity();
  EXPECT_EQ(model.limits()[6], std::make_pair(-kInf, kInf));  // continuous
  EXPECT_EQ(model.limits()[7], std::make_pair(0.015, 0.037));
  std::vector<std::string> names;
  for (const auto& g : model.links()) names.push_back(g.link);
  const std::vector<std::string> expected_links = {
      "wx250s/base_link",          "wx250s/gripper_bar_link", "wx250s/gripper_link",
      "wx250s/gripper_prop_link",  "wx250s/left_finger_link", "wx250s/lower_forearm_link",
      "wx250s/right_finger_link",  "wx250s/shoulder_link",    "wx250s/upper_arm_link",
      "wx250s/upper_forearm_link", "wx250s/wrist_link"};
  EXPECT_EQ(names, expected_links);

  // README: at q = 0 the point between the fingertips is at (0.458325, 0, 0.36065), x forward.
  std::vector<double> q(8, 0.0);
  q[7] = 0.025;
  Result<Mat4> ee = model.LinkPose(q, "wx250s/ee_gripper_link");
  ASSERT_TRUE(ee.ok());
  const Mat4 expected_ee = {1, 0, 0, 0.458325, 0, 1, 0, 0, 0, 0, 1, 0.36065, 0, 0, 0, 1};
  EXPECT_LT(MaxAbsDiff(*ee, expected_ee), 1e-12);

  // right_finger mimics left_finger with multiplier -1: the fingers at +-0.025 along y.
  Result<Mat4> fingers = model.LinkPose(q, "wx250s/fingers_link");
  Result<Mat4> left = model.LinkPose(q, "wx250s/left_finger_link");
  Result<Mat4> right = model.LinkPose(q, "wx250s/right_finger_link");
  ASSERT_TRUE(fingers.ok() && left.ok() && right.ok());
  const Eigen::Matrix4d inv = ToEigen(*fingers).inverse();
  EXPECT_LT(((inv * ToEigen(*left)).col(3).head<3>() - Eigen::Vector3d(0, 0.025, 0)).norm(), 1e-12);
  EXPECT_LT(((inv * ToEigen(*right)).col(3).head<3>() - Eigen::Vector3d(0, -0.025, 0)).norm(),
            1e-12);

  // Meshes are millimetre STLs with scale 0.001: in metres the whole arm at q = 0 spans about
  // 0.55 m (base back edge -0.157 to the fingertips ~0.46 + finger length); unscaled it would be
  // hundreds of metres.
  Result<std::vector<Mat4>> poses = model.LinkPoses(q);
  ASSERT_TRUE(poses.ok());
  Box3 all;
  for (size_t i = 0; i < poses->size(); ++i) {
    const Box3 b = BoundsOf(model.links()[i].mesh, ToEigen((*poses)[i]));
    all.Add(b.min);
    all.Add(b.max);
  }
  EXPECT_LT(all.extent().maxCoeff(), 1.0);
  EXPECT_GT(all.extent().maxCoeff(), 0.2);
  EXPECT_NEAR(all.min.z(), 0.0, 1e-6);  // the base's underside on z = 0

  // Link-frame boxes, scale and visual origin applied, measured with testdata/mesh_stats.py:
  //   mesh_stats.py meshes/wx250s_1_base.stl --scale 0.001 --rpy 0 0 1.5707963267948966
  //   mesh_stats.py meshes/wx250s_10_gripper_finger.stl --scale 0.001
  //       --rpy 3.141592653589793 3.141592653589793 0 --xyz 0 0.005 0
  const ExpectedMesh wx[] = {
      {"wx250s/base_link",
       1510,
       {-0.157, -0.076536, 0.0},
       {0.076536, 0.076536, 0.0716},
       0.09165288},
      {"wx250s/left_finger_link",
       444,
       {-0.01215, -0.011, -0.0145},
       {0.04315, 0.005047, 0.0145},
       0.00546643},
      {"wx250s/upper_arm_link",
       1408,
       {-0.01445, -0.0541, -0.01445},
       {0.061, 0.0541, 0.26845},
       0.04988500},
  };
  for (const ExpectedMesh& e : wx) {
    SCOPED_TRACE(e.link);
    const RobotLinkGeometry* g = FindLink(model, e.link);
    ASSERT_NE(g, nullptr);
    EXPECT_EQ(g->mesh.triangles.size(), e.triangles);
    const Box3 b = BoundsOf(g->mesh);
    EXPECT_LT((b.min - e.min).cwiseAbs().maxCoeff(), 1.01e-6) << b.min.transpose();
    EXPECT_LT((b.max - e.max).cwiseAbs().maxCoeff(), 1.01e-6) << b.max.transpose();
    EXPECT_NEAR(AreaOf(g->mesh), e.area, 1e-5 * e.area);
  }
}

// ---------------------------------------------------------------------------------------------
// Synthetic URDFs and meshes (always run)

// A Collada triangle in millimetres, Z_UP, under a node that translates it: the node matrix and the
// unit are applied, the up-axis is not.
TEST(RobotModelMeshes, ColladaNodeTransformAndUnitAppliedUpAxisNot) {
  TempDir dir;
  dir.Write("tri.dae", R"(<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="millimeter" meter="0.001"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries>
    <geometry id="tri-mesh" name="tri"><mesh>
      <source id="tri-pos">
        <float_array id="tri-pos-array" count="9">0 0 0 100 0 0 0 0 200</float_array>
        <technique_common><accessor source="#tri-pos-array" count="3" stride="3">
          <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
        </accessor></technique_common>
      </source>
      <vertices id="tri-vtx"><input semantic="POSITION" source="#tri-pos"/></vertices>
      <triangles count="1"><input semantic="VERTEX" source="#tri-vtx" offset="0"/><p>0 1 2</p></triangles>
    </mesh></geometry>
  </library_geometries>
  <library_visual_scenes><visual_scene id="Scene">
    <node id="n0"><matrix>1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1</matrix>
      <instance_geometry url="#tri-mesh"/></node>
  </visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#Scene"/></scene>
</COLLADA>
)");
  const std::string urdf = dir.Write("r.urdf", Urdf(MeshLink("base", "tri.dae")));
  const RobotModel model = LoadOrDie(urdf, "base");
  ASSERT_EQ(model.links().size(), 1u);
  const TriangleMesh& m = model.links()[0].mesh;
  ASSERT_EQ(m.triangles.size(), 1u);
  const auto& t = m.triangles[0];
  const std::array<double, 3> expected[3] = {
      {0.01, 0.02, 0.03}, {0.11, 0.02, 0.03}, {0.01, 0.02, 0.23}};
  for (int k = 0; k < 3; ++k) {
    EXPECT_LT((V(m.vertices[t[k]]) - V(expected[k])).norm(), 1e-7) << k;
  }
  EXPECT_TRUE(model.joint_names().empty());
}

TEST(RobotModelMeshes, PrimitivesOriginsScaleAndMirroring) {
  TempDir dir;
  dir.Write("cube.obj", CubeObj(0.1));
  const std::string body =
      "<link name=\"base\"><visual><origin xyz=\"1 2 3\" rpy=\"0 0 0.3\"/><geometry>"
      "<box size=\"0.2 0.3 0.4\"/></geometry></visual></link>\n"
      "<link name=\"cyl\"><visual><geometry><cylinder radius=\"0.05\" length=\"0.3\"/></geometry>"
      "</visual></link>\n"
      "<link name=\"ball\"><visual><geometry><sphere radius=\"0.07\"/></geometry></visual></link>\n"
      // Two visuals merged; the second mirrored in x and stretched in z.
      "<link name=\"cubes\"><visual><geometry><mesh filename=\"cube.obj\"/></geometry></visual>"
      "<visual><origin xyz=\"0 0 1\"/><geometry><mesh filename=\"cube.obj\" scale=\"-1 1 2\"/>"
      "</geometry></visual></link>\n" +
      Joint("j_cyl", "fixed", "base", "cyl") + Joint("j_ball", "fixed", "base", "ball") +
      Joint("j_cubes", "fixed", "base", "cubes");
  const std::string urdf = dir.Write("r.urdf", Urdf(body));
  const RobotModel model = LoadOrDie(urdf, "base");
  ASSERT_EQ(model.links().size(), 4u);
  EXPECT_EQ(model.links()[0].link, "ball");  // sorted by name
  EXPECT_EQ(model.links()[1].link, "base");
  EXPECT_EQ(model.links()[2].link, "cubes");
  EXPECT_EQ(model.links()[3].link, "cyl");

  const TriangleMesh& box = FindLink(model, "base")->mesh;
  EXPECT_EQ(box.triangles.size(), 12u);
  EXPECT_NEAR(AreaOf(box), 2 * (0.2 * 0.3 + 0.3 * 0.4 + 0.4 * 0.2), 1e-12);
  EXPECT_NEAR(SignedVolumeOf(box), 0.2 * 0.3 * 0.4, 1e-12);
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const auto& v : box.vertices) centre += V(v) / box.vertices.size();
  EXPECT_LT((centre - Eigen::Vector3d(1, 2, 3)).norm(), 1e-12);
  // yaw 0.3: the box's x edge (0.2) turned by 0.3 rad about z.
  const Eigen::Vector3d edge = V(box.vertices[1]) - V(box.vertices[0]);
  EXPECT_LT((edge - 0.2 * Eigen::Vector3d(std::cos(0.3), std::sin(0.3), 0)).norm(), 1e-12);

  const double r = 0.05, l = 0.3;
  const TriangleMesh& cyl = FindLink(model, "cyl")->mesh;
  const double n = RobotModel::kCylinderSegments;
  // The inscribed 64-gon prism's area and volume, exactly.
  const double polygon = 0.5 * n * r * r * std::sin(2 * kPi / n);
  EXPECT_NEAR(AreaOf(cyl), 2 * polygon + n * 2 * r * std::sin(kPi / n) * l, 1e-12);
  EXPECT_NEAR(SignedVolumeOf(cyl), polygon * l, 1e-12);
  EXPECT_NEAR(AreaOf(cyl), 2 * kPi * r * r + 2 * kPi * r * l, 0.002 * AreaOf(cyl));
  const Box3 cb = BoundsOf(cyl);
  EXPECT_NEAR(cb.min.z(), -0.15, 1e-12);
  EXPECT_NEAR(cb.max.z(), 0.15, 1e-12);

  const double rs = 0.07;
  const TriangleMesh& ball = FindLink(model, "ball")->mesh;
  EXPECT_EQ(ball.triangles.size(), 20u << (2 * RobotModel::kSphereSubdivisions));
  EXPECT_NEAR(AreaOf(ball), 4 * kPi * rs * rs, 0.005 * 4 * kPi * rs * rs);
  EXPECT_GT(SignedVolumeOf(ball), 0.99 * 4.0 / 3 * kPi * rs * rs * rs);
  double worst = 0;  // distance of the triangles' centroids from the true sphere
  for (const auto& t : ball.triangles) {
    const Eigen::Vector3d c =
        (V(ball.vertices[t[0]]) + V(ball.vertices[t[1]]) + V(ball.vertices[t[2]])) / 3;
    worst = std::max(worst, rs - c.norm());
  }
  EXPECT_LT(worst, 0.0012 * rs);  // measured 0.00114 r
  for (const auto& v : ball.vertices) EXPECT_NEAR(V(v).norm(), rs, 1e-15);

  // Two cubes: the mirrored copy stays outward-facing (positive volume), stretched to 0.2 in z.
  const TriangleMesh& cubes = FindLink(model, "cubes")->mesh;
  EXPECT_EQ(cubes.triangles.size(), 24u);  // quads triangulated
  EXPECT_NEAR(SignedVolumeOf(cubes), 0.001 + 0.002, 1e-9);
  const Box3 bb = BoundsOf(cubes);
  // (OBJ coordinates are read in single precision: 1e-8.)
  EXPECT_LT((bb.min - Eigen::Vector3d(-0.05, -0.05, -0.05)).norm(), 1e-8);
  EXPECT_LT((bb.max - Eigen::Vector3d(0.05, 0.05, 1.1)).norm(), 1e-8);
}

TEST(RobotModelKinematics, JointOrderMimicChainsAndLimits) {
  TempDir dir;
  const std::string body =
      "<link name=\"base\"/><link name=\"a\"/><link name=\"b\"/><link name=\"c\"/>"
      "<link name=\"d\"/><link name=\"e\"/><link name=\"f\"/>\n" +
      // Written b before a: joint_names() orders siblings by joint name.
      Joint("z_joint", "prismatic", "base", "b",
            "<axis xyz=\"1 0 0\"/><limit lower=\"-1\" upper=\"2\" effort=\"1\" velocity=\"1\"/>") +
      Joint("a_joint", "continuous", "base", "a", "<axis xyz=\"0 0 1\"/>") +
      // c follows z_joint: 2 * z + 0.1; d follows c: -1 * c + 0.5 (so -2 z + 0.4).
      Joint("c_joint", "prismatic", "b", "c",
            "<axis xyz=\"0 1 0\"/><limit lower=\"-9\" upper=\"9\" effort=\"1\" velocity=\"1\"/>"
            "<mimic joint=\"z_joint\" multiplier=\"2\" offset=\"0.1\"/>") +
      Joint("d_joint", "prismatic", "c", "d",
            "<axis xyz=\"0 0 1\"/><limit lower=\"-9\" upper=\"9\" effort=\"1\" velocity=\"1\"/>"
            "<mimic joint=\"c_joint\" multiplier=\"-1\" offset=\"0.5\"/>") +
      Joint("e_joint", "revolute", "d", "e",
            "<origin xyz=\"0 0 1\"/><axis xyz=\"0 0 1\"/>"
            "<limit lower=\"-0.5\" upper=\"0.7\" effort=\"1\" velocity=\"1\"/>") +
      Joint("f_joint", "fixed", "e", "f", "<origin xyz=\"1 0 0\"/>");
  const std::string urdf = dir.Write("r.urdf", Urdf(body));
  const RobotModel model = LoadOrDie(urdf, "base");
  const std::vector<std::string> joints = {"a_joint", "z_joint", "e_joint"};
  EXPECT_EQ(model.joint_names(), joints);
  constexpr double kInf = std::numeric_limits<double>::infinity();
  EXPECT_EQ(model.limits()[0], std::make_pair(-kInf, kInf));
  EXPECT_EQ(model.limits()[1], std::make_pair(-1.0, 2.0));
  EXPECT_EQ(model.limits()[2], std::make_pair(-0.5, 0.7));
  EXPECT_TRUE(model.links().empty());

  const double z = 0.3, yaw = 0.4;
  const std::vector<double> q = {1.0, z, yaw};
  Result<Mat4> c = model.LinkPose(q, "c");
  Result<Mat4> d = model.LinkPose(q, "d");
  Result<Mat4> f = model.LinkPose(q, "f");
  ASSERT_TRUE(c.ok() && d.ok() && f.ok());
  EXPECT_NEAR((*c)[3], z, 1e-15);
  EXPECT_NEAR((*c)[7], 2 * z + 0.1, 1e-15);
  EXPECT_NEAR((*d)[11], -(2 * z + 0.1) + 0.5, 1e-15);
  const Mat4 expected_f = {std::cos(yaw),
                           -std::sin(yaw),
                           0,
                           z + std::cos(yaw),
                           std::sin(yaw),
                           std::cos(yaw),
                           0,
                           2 * z + 0.1 + std::sin(yaw),
                           0,
                           0,
                           1,
                           -(2 * z + 0.1) + 0.5 + 1,
                           0,
                           0,
                           0,
                           1};
  EXPECT_LT(MaxAbsDiff(*f, expected_f), 1e-15);
}

TEST(RobotModelMeshes, PackageAndFileUris) {
  TempDir dir;
  dir.Write("ws/src/my_description/meshes/cube.obj", CubeObj(0.1));
  const std::string abs = (dir.path() / "ws/src/my_description/meshes/cube.obj").string();
  const std::string body = MeshLink("base", "package://my_description/meshes/cube.obj") +
                           MeshLink("other", "file://" + abs, " scale=\"2 2 2\"") +
                           Joint("j", "fixed", "base", "other");
  // package:// is found two folders up (ws/src/my_description/urdf -> ws/src).
  const std::string urdf = dir.Write("ws/src/my_description/urdf/r.urdf", Urdf(body));
  const RobotModel model = LoadOrDie(urdf, "base");
  ASSERT_EQ(model.links().size(), 2u);
  EXPECT_NEAR(BoundsOf(model.links()[0].mesh).extent().x(), 0.1, 1e-8);
  EXPECT_NEAR(BoundsOf(model.links()[1].mesh).extent().x(), 0.2, 1e-8);  // scale 2

  // A package that is nowhere above the URDF.
  const std::string missing = dir.Write("ws/src/my_description/urdf/missing.urdf",
                                        Urdf(MeshLink("base", "package://nopkg/cube.obj")));
  Result<RobotModel> r = RobotModel::FromUrdfFile(missing, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
  const std::string& msg = r.status().message();
  EXPECT_NE(msg.find(missing), std::string::npos) << msg;
  EXPECT_NE(msg.find("link 'base'"), std::string::npos) << msg;
  EXPECT_NE(msg.find("package://nopkg/cube.obj"), std::string::npos) << msg;
  EXPECT_NE(msg.find("package 'nopkg'"), std::string::npos) << msg;

  const std::string http = dir.Write("http.urdf", Urdf(MeshLink("base", "http://x/cube.obj")));
  r = RobotModel::FromUrdfFile(http, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("unsupported URI scheme 'http://'"), std::string::npos)
      << r.status().message();
}

// ---------------------------------------------------------------------------------------------
// Errors

TEST(RobotModelErrors, MissingMeshNamesUrdfLinkAndPath) {
  TempDir dir;
  const std::string urdf = dir.Write(
      "r.urdf", Urdf("<link name=\"base\"/>" + MeshLink("arm", "meshes/gone.stl") +
                     Joint("j", "revolute", "base", "arm",
                           "<limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/>")));
  Result<RobotModel> r = RobotModel::FromUrdfFile(urdf, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
  const std::string& msg = r.status().message();
  EXPECT_EQ(msg.rfind(urdf, 0), 0u) << msg;  // starts with the URDF's path
  EXPECT_NE(msg.find("link 'arm'"), std::string::npos) << msg;
  EXPECT_NE(msg.find("'meshes/gone.stl'"), std::string::npos) << msg;
  EXPECT_NE(msg.find((dir.path() / "meshes/gone.stl").string()), std::string::npos) << msg;
}

TEST(RobotModelErrors, UnreadableMeshNamesTheFile) {
  TempDir dir;
  dir.Write("junk.stl", "this is not a mesh\n");
  const std::string urdf = dir.Write("r.urdf", Urdf(MeshLink("base", "junk.stl")));
  Result<RobotModel> r = RobotModel::FromUrdfFile(urdf, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("link 'base'"), std::string::npos) << r.status().message();
  EXPECT_NE(r.status().message().find("junk.stl"), std::string::npos) << r.status().message();
}

TEST(RobotModelErrors, BadUrdfs) {
  TempDir dir;
  Result<RobotModel> r = RobotModel::FromUrdfFile((dir.path() / "nope.urdf").string(), "base");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
  EXPECT_NE(r.status().message().find("nope.urdf"), std::string::npos);

  const std::string not_xml = dir.Write("bad.urdf", "<robot name=\"x\"><link name=\"a\">");
  r = RobotModel::FromUrdfFile(not_xml, "a");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("not valid XML"), std::string::npos) << r.status().message();

  const std::string ok = dir.Write("ok.urdf", Urdf("<link name=\"base\"/>"));
  r = RobotModel::FromUrdfFile(ok, "bse");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("base link 'bse'"), std::string::npos)
      << r.status().message();
  EXPECT_NE(r.status().message().find("'base'"), std::string::npos) << r.status().message();

  const std::string floating = dir.Write(
      "floating.urdf",
      Urdf("<link name=\"base\"/><link name=\"obj\"/>" + Joint("free", "floating", "base", "obj")));
  r = RobotModel::FromUrdfFile(floating, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("joint 'free'"), std::string::npos) << r.status().message();
  EXPECT_NE(r.status().message().find("floating"), std::string::npos);
  // Above base_link it does not matter.
  EXPECT_TRUE(RobotModel::FromUrdfFile(floating, "obj").ok());

  const std::string bad_mimic = dir.Write(
      "mimic.urdf", Urdf("<link name=\"base\"/><link name=\"a\"/>" +
                         Joint("j", "prismatic", "base", "a",
                               "<limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/>"
                               "<mimic joint=\"ghost\"/>")));
  r = RobotModel::FromUrdfFile(bad_mimic, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("mimic joint 'j' follows joint 'ghost'"), std::string::npos)
      << r.status().message();

  const std::string bad_box =
      dir.Write("box.urdf", Urdf("<link name=\"base\"><visual><geometry><box size=\"0 1 1\"/>"
                                 "</geometry></visual></link>"));
  r = RobotModel::FromUrdfFile(bad_box, "base");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("link 'base'"), std::string::npos) << r.status().message();
  EXPECT_NE(r.status().message().find("box size"), std::string::npos) << r.status().message();
}

TEST(RobotModelErrors, BadJointValuesAndUnknownLinks) {
  TempDir dir;
  const std::string urdf = dir.Write(
      "r.urdf", Urdf("<link name=\"base\"/><link name=\"a\"/><link name=\"b\"/>" +
                     Joint("j1", "continuous", "base", "a") + Joint("j2", "continuous", "a", "b")));
  const RobotModel model = LoadOrDie(urdf, "base");
  const std::vector<double> short_q = {0.0};
  Result<std::vector<Mat4>> poses = model.LinkPoses(short_q);
  ASSERT_FALSE(poses.ok());
  EXPECT_EQ(poses.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(poses.status().message().find("got 1 joint values"), std::string::npos);
  Result<Mat4> pose = model.LinkPose(short_q, "b");
  ASSERT_FALSE(pose.ok());
  EXPECT_EQ(pose.status().code(), StatusCode::kInvalidArgument);

  for (double bad : {std::nan(""), std::numeric_limits<double>::infinity()}) {
    const std::vector<double> q = {0.0, bad};
    poses = model.LinkPoses(q);
    ASSERT_FALSE(poses.ok());
    EXPECT_EQ(poses.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(poses.status().message().find("joint 'j2'"), std::string::npos)
        << poses.status().message();
    pose = model.LinkPose(q, "a");
    ASSERT_FALSE(pose.ok());
    EXPECT_NE(pose.status().message().find("joint 'j2'"), std::string::npos);
  }

  pose = model.LinkPose(std::vector<double>{0.0, 0.0}, "tool0");
  ASSERT_FALSE(pose.ok());
  EXPECT_EQ(pose.status().code(), StatusCode::kNotFound);
  EXPECT_NE(pose.status().message().find("no link 'tool0'"), std::string::npos);
  EXPECT_NE(pose.status().message().find("'a', 'b', 'base'"), std::string::npos)
      << pose.status().message();
}

// ---------------------------------------------------------------------------------------------
// Surface sampling

TriangleMesh UnitBox() {
  TriangleMesh m;
  for (int i = 0; i < 8; ++i)
    m.vertices.push_back({double(i & 1), double((i >> 1) & 1), double((i >> 2) & 1)});
  m.triangles = {{0, 2, 3}, {0, 3, 1}, {4, 5, 7}, {4, 7, 6}, {0, 1, 5}, {0, 5, 4},
                 {2, 6, 7}, {2, 7, 3}, {0, 4, 6}, {0, 6, 2}, {1, 3, 7}, {1, 7, 5}};
  return m;
}

// For each sample, a triangle of `mesh` with the sample's normal whose plane holds the sample
// (|n.(p - v0)| < 1e-12) and that contains it (barycentric coordinates >= -1e-9). Brute force.
void ExpectSamplesOnTheirTriangles(const TriangleMesh& mesh, const SurfaceSamples& s) {
  ASSERT_EQ(s.points.size(), s.normals.size());
  int bad = 0;
  for (size_t k = 0; k < s.points.size(); ++k) {
    const Eigen::Vector3d p = V(s.points[k]), n = V(s.normals[k]);
    if (std::abs(n.norm() - 1) > 1e-12) ++bad;
    bool found = false;
    for (const auto& t : mesh.triangles) {
      const Eigen::Vector3d a = V(mesh.vertices[t[0]]), e1 = V(mesh.vertices[t[1]]) - a,
                            e2 = V(mesh.vertices[t[2]]) - a;
      const Eigen::Vector3d c = e1.cross(e2);
      if (c.norm() == 0 || c.normalized().dot(n) < 1 - 1e-12) continue;
      if (std::abs(n.dot(p - a)) >= 1e-12) continue;
      // Barycentric coordinates of p in the triangle's plane.
      const double d11 = e1.dot(e1), d12 = e1.dot(e2), d22 = e2.dot(e2);
      const double dp1 = (p - a).dot(e1), dp2 = (p - a).dot(e2), det = d11 * d22 - d12 * d12;
      const double u = (d22 * dp1 - d12 * dp2) / det, w = (d11 * dp2 - d12 * dp1) / det;
      if (u >= -1e-9 && w >= -1e-9 && u + w <= 1 + 1e-9) {
        found = true;
        break;
      }
    }
    if (!found) ++bad;
  }
  EXPECT_EQ(bad, 0) << "of " << s.points.size() << " samples";
}

TEST(SampleSurfaceWithNormals, UnitBox) {
  const TriangleMesh box = UnitBox();
  EXPECT_DOUBLE_EQ(AreaOf(box), 6.0);
  const double spacing = 0.02;
  const SurfaceSamples a = SampleSurfaceWithNormals(box, spacing, 7);
  EXPECT_EQ(a.points.size(), 15000u);  // round(6 / 0.02^2)
  ExpectSamplesOnTheirTriangles(box, a);
  // Stratified by area: each face gets its sixth, to a sample or two.
  int per_face[6] = {};
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (size_t k = 0; k < a.points.size(); ++k) {
    const Eigen::Vector3d n = V(a.normals[k]);
    int axis;
    n.cwiseAbs().maxCoeff(&axis);
    ++per_face[2 * axis + (n[axis] > 0)];
    mean += V(a.points[k]) / a.points.size();
  }
  for (int f = 0; f < 6; ++f) EXPECT_NEAR(per_face[f], 2500, 2) << f;
  EXPECT_LT((mean - Eigen::Vector3d(0.5, 0.5, 0.5)).norm(), 0.01);
  // Outward normals for the outward-wound box.
  for (size_t k = 0; k < a.points.size(); ++k) {
    EXPECT_GT(V(a.normals[k]).dot(V(a.points[k]) - Eigen::Vector3d(0.5, 0.5, 0.5)), 0);
  }

  const SurfaceSamples b = SampleSurfaceWithNormals(box, spacing, 7);
  EXPECT_EQ(a.points, b.points);
  EXPECT_EQ(a.normals, b.normals);
  const SurfaceSamples c = SampleSurfaceWithNormals(box, spacing, 8);
  EXPECT_EQ(c.points.size(), a.points.size());
  EXPECT_NE(c.points, a.points);
}

TEST(SampleSurfaceWithNormals, FixedAlgorithmGivesFixedValues) {
  // The first sample of seed 1 on the unit box, recomputed by hand from SplitMix64: pins the
  // generator and the mapping, so that a change of either (or of the platform) shows.
  const SurfaceSamples s = SampleSurfaceWithNormals(UnitBox(), 0.5, 1);
  ASSERT_EQ(s.points.size(), 24u);
  uint64_t state = 1;
  auto next = [&state] {
    uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return static_cast<double>((z ^ (z >> 31)) >> 11) * 0x1.0p-53;
  };
  next();  // sample 0's place in [0, 6/24) of the area: in triangle 0 (area 0.5) whatever it is
  const double s1 = std::sqrt(next()), r2 = next();
  const TriangleMesh box = UnitBox();
  const auto& t = box.triangles[0];
  const Eigen::Vector3d a = V(box.vertices[t[0]]);
  const Eigen::Vector3d p =
      a + s1 * (1 - r2) * (V(box.vertices[t[1]]) - a) + s1 * r2 * (V(box.vertices[t[2]]) - a);
  EXPECT_EQ(V(s.points[0]), p);
  EXPECT_EQ(V(s.normals[0]), Eigen::Vector3d(0, 0, -1));
}

TEST(SampleSurfaceWithNormals, DegenerateTrianglesAndBadSpacing) {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}, {0, 1, 0}};
  m.triangles = {{0, 1, 2},   // collinear: zero area
                 {0, 0, 3},   // repeated vertex
                 {0, 1, 3},   // the only real one, area 0.5, normal +z
                 {0, 1, 9}};  // out of range
  const SurfaceSamples s = SampleSurfaceWithNormals(m, 0.01, 3);
  EXPECT_EQ(s.points.size(), 5000u);
  for (size_t k = 0; k < s.points.size(); ++k) {
    EXPECT_EQ(V(s.normals[k]), Eigen::Vector3d(0, 0, 1));
    EXPECT_EQ(s.points[k][2], 0.0);
    EXPECT_LE(s.points[k][0] + s.points[k][1], 1.0 + 1e-15);
  }
  EXPECT_TRUE(SampleSurfaceWithNormals(m, 0.0, 3).points.empty());
  EXPECT_TRUE(SampleSurfaceWithNormals(m, -1.0, 3).points.empty());
  EXPECT_TRUE(SampleSurfaceWithNormals(m, std::nan(""), 3).points.empty());
  EXPECT_TRUE(SampleSurfaceWithNormals(TriangleMesh{}, 0.01, 3).points.empty());
  EXPECT_TRUE(SampleSurfaceWithNormals(m, 10.0, 3).points.empty());  // 0.5 / 100 rounds to 0
}

TEST(SampleSurfaceWithNormals, PandaLinkMesh) {
  SKIP_WITHOUT_ROBOTS();
  const RobotModel model = LoadOrDie(kPandaUrdf, "panda_link0");
  const TriangleMesh& mesh = FindLink(model, "panda_link7")->mesh;
  const double spacing = 0.005;
  const SurfaceSamples s = SampleSurfaceWithNormals(mesh, spacing, 42);
  // Area 0.04169266 m^2 (testdata/mesh_stats.py, see kPandaMeshes): ~1668 samples at 5 mm.
  const double expected = 0.04169266 / (spacing * spacing);
  EXPECT_NEAR(static_cast<double>(s.points.size()), expected, 0.1 * expected);
  ExpectSamplesOnTheirTriangles(mesh, s);
  const SurfaceSamples again = SampleSurfaceWithNormals(mesh, spacing, 42);
  EXPECT_EQ(s.points, again.points);
  EXPECT_EQ(s.normals, again.normals);
}

}  // namespace
}  // namespace lastcot
