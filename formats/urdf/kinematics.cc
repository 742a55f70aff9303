#include "formats/urdf/kinematics.h"

#include <urdf_model/model.h>

#include <algorithm>
#include <cmath>
#include <kdl/chain.hpp>
#include <kdl/chainfksolverpos_recursive.hpp>
#include <kdl/frames.hpp>
#include <kdl/jntarray.hpp>
#include <kdl/tree.hpp>
#include <kdl_parser/kdl_parser.hpp>
#include <limits>
#include <map>

#include "formats/urdf/urdf_parse.h"

namespace lastcot {

struct KinematicChain::Impl {
  // A prototype that is only ever copied, never evaluated: see Forward().
  KDL::Chain chain;
  std::vector<std::string> joint_names;
  std::vector<std::pair<double, double>> limits;
  std::string base_link;
  std::string tip_link;
  std::string source;
};

namespace {

using urdf_internal::JointTypeName;
using urdf_internal::SomeLinkNames;

// The URDF joints from base_link down to tip_link, in chain order. Checked here rather than left to
// KDL::Tree::getChain because getChain also accepts a tip above or beside the base (it walks up
// through the common ancestor), which for a "base_from_tip" API is almost always a caller mistake.
Result<std::vector<urdf::JointConstSharedPtr>> JointsFromBaseToTip(
    const urdf::ModelInterface& model, const std::string& base_link, const std::string& tip_link) {
  if (model.getLink(base_link) == nullptr) {
    return InvalidData("base link '" + base_link +
                       "' not in the URDF; links: " + SomeLinkNames(model));
  }
  if (model.getLink(tip_link) == nullptr) {
    return InvalidData("tip link '" + tip_link +
                       "' not in the URDF; links: " + SomeLinkNames(model));
  }
  std::vector<urdf::JointConstSharedPtr> joints;
  std::vector<std::string> path;  // tip up to the root, for the error message
  urdf::LinkConstSharedPtr link = model.getLink(tip_link);
  while (link != nullptr && link->name != base_link) {
    path.push_back(link->name);
    if (link->parent_joint == nullptr) {
      link = nullptr;
      break;
    }
    joints.push_back(link->parent_joint);
    link = link->getParent();
  }
  if (link == nullptr) {
    std::string up;
    for (const auto& p : path) up += (up.empty() ? "" : " -> ") + p;
    return InvalidData("tip link '" + tip_link + "' is not downstream of base link '" + base_link +
                       "' (from the tip up to the root: " + up + ")");
  }
  std::reverse(joints.begin(), joints.end());
  for (const auto& j : joints) {
    if (j->type == urdf::Joint::FLOATING || j->type == urdf::Joint::PLANAR ||
        j->type == urdf::Joint::UNKNOWN) {
      return InvalidData("joint '" + j->name + "' between '" + base_link + "' and '" + tip_link +
                         "' is " + JointTypeName(j->type) +
                         "; only revolute, continuous, prismatic and fixed joints are supported");
    }
  }
  return joints;
}

}  // namespace

KinematicChain::KinematicChain(std::shared_ptr<const Impl> impl) : impl_(std::move(impl)) {}

Result<KinematicChain> KinematicChain::FromUrdfFile(const std::string& path,
                                                    const std::string& base_link,
                                                    const std::string& tip_link) {
  Result<std::string> xml = urdf_internal::ReadUrdfFile(path);
  if (!xml.ok()) return xml.status().WithContext(path);
  return FromUrdfString(*xml, base_link, tip_link, path);
}

Result<KinematicChain> KinematicChain::FromUrdfString(const std::string& xml,
                                                      const std::string& base_link,
                                                      const std::string& tip_link,
                                                      const std::string& source_name) {
  Result<urdf::ModelInterfaceSharedPtr> model = urdf_internal::ParseUrdf(xml, source_name);
  if (!model.ok()) return model.status();

  Result<std::vector<urdf::JointConstSharedPtr>> urdf_joints =
      JointsFromBaseToTip(**model, base_link, tip_link);
  if (!urdf_joints.ok()) return urdf_joints.status().WithContext(source_name);

  KDL::Tree tree;
  if (!kdl_parser::treeFromUrdfModel(**model, tree)) {
    return InvalidData(source_name + ": kdl_parser could not build a KDL tree from the URDF");
  }
  auto impl = std::make_shared<Impl>();
  if (!tree.getChain(base_link, tip_link, impl->chain)) {
    return Internal(source_name + ": KDL found no chain '" + base_link + "' -> '" + tip_link +
                    "' although the URDF has one");
  }
  std::map<std::string, urdf::JointConstSharedPtr> by_name;
  for (const auto& j : *urdf_joints) by_name[j->name] = j;
  constexpr double kInf = std::numeric_limits<double>::infinity();
  for (unsigned i = 0; i < impl->chain.getNrOfSegments(); ++i) {
    const KDL::Joint& kj = impl->chain.getSegment(i).getJoint();
    if (kj.getType() == KDL::Joint::Fixed) continue;
    impl->joint_names.push_back(kj.getName());
    auto it = by_name.find(kj.getName());
    if (it == by_name.end()) {
      return Internal(source_name + ": KDL joint '" + kj.getName() + "' not found in the URDF");
    }
    const urdf::JointConstSharedPtr& uj = it->second;
    if (uj->type != urdf::Joint::CONTINUOUS && uj->limits != nullptr) {
      impl->limits.emplace_back(uj->limits->lower, uj->limits->upper);
    } else {
      impl->limits.emplace_back(-kInf, kInf);
    }
  }
  if (impl->joint_names.empty()) {
    return InvalidData(source_name + ": the chain '" + base_link + "' -> '" + tip_link +
                       "' has no movable joint (" + std::to_string(urdf_joints->size()) +
                       " fixed)");
  }
  impl->base_link = base_link;
  impl->tip_link = tip_link;
  impl->source = source_name;
  return KinematicChain(std::move(impl));
}

const std::vector<std::string>& KinematicChain::joint_names() const { return impl_->joint_names; }
int KinematicChain::num_joints() const { return static_cast<int>(impl_->joint_names.size()); }
const std::vector<std::pair<double, double>>& KinematicChain::limits() const {
  return impl_->limits;
}
const std::string& KinematicChain::base_link() const { return impl_->base_link; }
const std::string& KinematicChain::tip_link() const { return impl_->tip_link; }

Result<Mat4> KinematicChain::Forward(std::span<const double> q) const {
  if (static_cast<int>(q.size()) != num_joints()) {
    return InvalidArgument("forward kinematics " + impl_->base_link + " -> " + impl_->tip_link +
                           ": got " + std::to_string(q.size()) + " joint values, the chain has " +
                           std::to_string(num_joints()));
  }
  KDL::JntArray joints(q.size());
  for (size_t i = 0; i < q.size(); ++i) {
    if (!std::isfinite(q[i])) {
      return InvalidArgument("forward kinematics " + impl_->base_link + " -> " + impl_->tip_link +
                             ": joint '" + impl_->joint_names[i] + "' (index " + std::to_string(i) +
                             ") is not finite");
    }
    joints(i) = q[i];
  }
  // KDL is not thread-safe even through const methods: KDL::Joint::pose() caches its last q and
  // pose in `mutable` members (kdl/joint.hpp), so two threads evaluating one chain race (the
  // concurrency test caught wrong poses). Each call therefore evaluates its own copy of the
  // prototype chain, which no thread ever evaluates, so concurrent copies only read it. The copy
  // (one Segment per link) and the solver (which keeps a reference) are cheap next to the FK.
  const KDL::Chain chain = impl_->chain;
  KDL::ChainFkSolverPos_recursive solver(chain);
  KDL::Frame frame;
  if (int rc = solver.JntToCart(joints, frame); rc < 0) {
    return Internal("KDL ChainFkSolverPos_recursive failed with code " + std::to_string(rc));
  }
  Mat4 m{};
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) m[4 * r + c] = frame.M(r, c);
    m[4 * r + 3] = frame.p(r);
  }
  m[15] = 1.0;
  return m;
}

}  // namespace lastcot
