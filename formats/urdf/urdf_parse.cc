#include "formats/urdf/urdf_parse.h"

#include <console_bridge/console.h>
#include <tinyxml2.h>
#include <urdf_parser/urdf_parser.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <mutex>
#include <sstream>
#include <vector>

namespace lastcot::urdf_internal {
namespace {

// While we parse, a handler collects urdfdom's error messages (so the Status carries them) and
// forwards everything below error level to the previous handler. console_bridge's handler is
// process-global, so parses are serialised; a message another thread logs in that window lands in
// our Status.
class CapturingOutputHandler : public console_bridge::OutputHandler {
 public:
  explicit CapturingOutputHandler(console_bridge::OutputHandler* previous) : previous_(previous) {}
  void log(const std::string& text, console_bridge::LogLevel level, const char* filename,
           int line) override {
    if (level >= console_bridge::CONSOLE_BRIDGE_LOG_ERROR) {
      if (!errors_.empty()) errors_ += "; ";
      errors_ += text;
    } else if (previous_ != nullptr) {
      previous_->log(text, level, filename, line);
    }
  }
  const std::string& errors() const { return errors_; }

 private:
  console_bridge::OutputHandler* previous_;
  std::string errors_;
};

Result<urdf::ModelInterfaceSharedPtr> ParseWithUrdfdom(const std::string& xml) {
  static std::mutex mu;
  std::lock_guard<std::mutex> lock(mu);
  console_bridge::OutputHandler* previous = console_bridge::getOutputHandler();
  CapturingOutputHandler capture(previous);
  console_bridge::useOutputHandler(&capture);
  urdf::ModelInterfaceSharedPtr model = urdf::parseURDF(xml);
  console_bridge::useOutputHandler(previous);
  if (model == nullptr) {
    return InvalidData("urdfdom rejected the URDF: " + (capture.errors().empty()
                                                            ? std::string("(no reason given)")
                                                            : capture.errors()));
  }
  return model;
}

}  // namespace

Result<std::string> ReadUrdfFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound(std::string("cannot open URDF file: ") + std::strerror(errno));
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) return IoError("read failed");
  return buffer.str();
}

Result<urdf::ModelInterfaceSharedPtr> ParseUrdf(const std::string& xml,
                                                const std::string& source_name) {
  {
    tinyxml2::XMLDocument doc;
    if (doc.Parse(xml.data(), xml.size()) != tinyxml2::XML_SUCCESS) {
      return InvalidData(source_name + ": not valid XML: " + doc.ErrorStr());
    }
    const tinyxml2::XMLElement* root = doc.RootElement();
    if (root == nullptr || std::string(root->Name()) != "robot") {
      return InvalidData(source_name + ": not a URDF: root element is <" +
                         (root ? root->Name() : "") + ">, expected <robot>");
    }
  }
  Result<urdf::ModelInterfaceSharedPtr> model = ParseWithUrdfdom(xml);
  if (!model.ok()) return model.status().WithContext(source_name);
  return model;
}

std::string SomeLinkNames(const urdf::ModelInterface& model) {
  std::vector<urdf::LinkSharedPtr> links;
  model.getLinks(links);
  std::vector<std::string> names;
  for (const auto& l : links) names.push_back(l->name);
  std::sort(names.begin(), names.end());
  constexpr size_t kMaxNames = 8;
  std::string out;
  for (size_t i = 0; i < names.size() && i < kMaxNames; ++i) {
    if (i > 0) out += ", ";
    out += "'" + names[i] + "'";
  }
  if (names.size() > kMaxNames) out += ", ...";
  out += " (" + std::to_string(names.size()) + " links)";
  return out;
}

const char* JointTypeName(int type) {
  switch (type) {
    case urdf::Joint::REVOLUTE:
      return "revolute";
    case urdf::Joint::CONTINUOUS:
      return "continuous";
    case urdf::Joint::PRISMATIC:
      return "prismatic";
    case urdf::Joint::FLOATING:
      return "floating";
    case urdf::Joint::PLANAR:
      return "planar";
    case urdf::Joint::FIXED:
      return "fixed";
    default:
      return "unknown";
  }
}

}  // namespace lastcot::urdf_internal
