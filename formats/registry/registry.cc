// The reader registry: one explicit line per input format. Adding a format = one source file in
// formats/<name>/ plus one line here.
#include <string>
#include <vector>

#include "formats/hdf5/robomimic_reader.h"
#include "formats/hdf5/teleop_reader.h"
#include "formats/rgbd/open3d_reader.h"
#include "formats/rgbd/pcl_grabber_reader.h"
#include "formats/rgbd/tum_reader.h"
#include "formats/rlbench/rlbench_reader.h"
#include "formats/rlds/rlds_reader.h"
#include "formats/rosbag/rosbag_reader.h"
#include "pipeline/reader.h"

namespace lastcot {

const std::vector<ReaderRegistration>& RegisteredReaders() {
  static const std::vector<ReaderRegistration> kReaders = {
      RldsReaderRegistration(),
      RlbenchReaderRegistration(),
      TumReaderRegistration(),
      Open3dReaderRegistration(),
      PclGrabberReaderRegistration(),
      RosbagReaderRegistration(),
      RobomimicReaderRegistration(),
      TeleopReaderRegistration(),
  };
  return kReaders;
}

Result<std::unique_ptr<EpisodeReader>> CreateReader(const std::string& name,
                                                    const nlohmann::json& options) {
  std::string known;
  for (const ReaderRegistration& r : RegisteredReaders()) {
    if (r.name == name) return r.create(options);
    known += (known.empty() ? "" : ", ") + r.name;
  }
  return InvalidArgument("unknown input format '" + name + "' (known formats: " + known + ")");
}

Result<std::string> SniffFormat(const std::string& input) {
  std::string known;
  for (const ReaderRegistration& r : RegisteredReaders()) {
    if (r.sniff(input)) return r.name;
    known += (known.empty() ? "" : ", ") + r.name;
  }
  return InvalidArgument("cannot tell the format of '" + input +
                         "'; name it in the recipe as input.format (known formats: " + known + ")");
}

}  // namespace lastcot
