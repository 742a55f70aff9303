// Internal to formats/urdf: reading and parsing a URDF with urdfdom, shared by kinematics.cc and
// robot_model.cc. Not a public header (it exposes urdfdom's types; the public APIs do not).
//
// Why shared: urdfdom reports its reasons through console_bridge's process-global output handler,
// which ParseUrdf swaps while it parses. Swapping it from two places under two different mutexes
// would race (one parse could restore a handler that the other has already destroyed), so every
// parse in the project goes through this one function and its one mutex.
#pragma once

#include <urdf_model/model.h>
#include <urdf_world/types.h>  // urdf::ModelInterfaceSharedPtr

#include <string>

#include "pipeline/status.h"

namespace lastcot::urdf_internal {

// The file's bytes. NotFound (with strerror) if it cannot be opened, IoError if the read fails.
// The message does not name the path: callers add it with WithContext.
Result<std::string> ReadUrdfFile(const std::string& path);

// tinyxml2 first (it says where the XML breaks; urdfdom only says that it does), then urdfdom.
// Every error is InvalidData and starts with `source_name` (e.g. the URDF's path).
Result<urdf::ModelInterfaceSharedPtr> ParseUrdf(const std::string& xml,
                                                const std::string& source_name);

// "'a', 'b', ... (12 links)": enough names for a user to spot a typo without flooding the message.
std::string SomeLinkNames(const urdf::ModelInterface& model);

// "revolute", "fixed", ... for urdf::Joint::type.
const char* JointTypeName(int type);

}  // namespace lastcot::urdf_internal
