// Writes small synthetic HDF5 files for the robomimic reader's tests: helpers for single
// datasets/attributes (any file type: float16, bool enum, zero-width) and a whole file in exactly
// LIBERO's layout (Lifelong-Robot-Learning/LIBERO scripts/create_dataset.py):
//
//   data@{env_name, problem_info (JSON: language_instruction ...), env_args (JSON),
//         bddl_file_name, macros_image_convention, total}
//   data/demo_i@num_samples, data/demo_i/{actions (T,7), states, robot_states, rewards (T),
//         dones (T), obs/{agentview_rgb, eye_in_hand_rgb (T,H,W,3 uint8), gripper_states (T,2),
//         joint_states (T,7), ee_pos (T,3), ee_ori (T,3, axis-angle), ee_states (T,6)}}
//
// The values are synthetic (deterministic formulas, not from a simulator). Usage:
//   h5test::LiberoFile f = h5test::MakeSyntheticLibero(2, 12);
//   ASSERT_TRUE(h5test::WriteLiberoFile(path, f).ok());
#pragma once

#include <H5Cpp.h>

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "pipeline/status.h"

namespace lastcot::h5test {

// IEEE half precision as h5py writes numpy float16.
H5::FloatType Float16Type();
// numpy bool as h5py writes it: enum {FALSE = 0, TRUE = 1} over int8.
H5::EnumType BoolType();

// Numeric dataset of `dims` from doubles, stored as `file_type` (HDF5 converts).
void WriteNumbers(H5::Group& g, const std::string& name, const std::vector<hsize_t>& dims,
                  const std::vector<double>& values,
                  const H5::DataType& file_type = H5::PredType::IEEE_F64LE);
void WriteBools(H5::Group& g, const std::string& name, const std::vector<hsize_t>& dims,
                const std::vector<int8_t>& values);
void WriteBytes(H5::Group& g, const std::string& name, const std::vector<hsize_t>& dims,
                const std::vector<uint8_t>& values);
// (T,) variable-length uint8 sequences, as h5py writes special_dtype(vlen=np.uint8) (RoboMIND's
// encoded images).
void WriteVlenBytes(H5::Group& g, const std::string& name, const std::vector<std::string>& rows);
// Numeric attribute of any length (an intrinsics vector), float64.
void WriteNumbersAttr(H5::H5Object& obj, const std::string& name,
                      const std::vector<double>& values);
// Opens the group at '/'-separated `path` under `root`, creating missing groups.
H5::Group MakeGroups(H5::Group& root, const std::string& path);
// Variable-length UTF-8 string attribute (h5py's str).
void WriteStringAttr(H5::H5Object& obj, const std::string& name, const std::string& value);
void WriteInt64Attr(H5::H5Object& obj, const std::string& name, int64_t value);
void WriteBoolAttr(H5::H5Object& obj, const std::string& name, bool value);

struct LiberoDemo {
  int64_t steps = 0;
  std::vector<double> actions;         // T x 7
  std::vector<double> ee_pos;          // T x 3
  std::vector<double> ee_ori;          // T x 3
  std::vector<double> gripper_states;  // T x 2
  std::vector<double> joint_states;    // T x 7
  std::vector<double> rewards, dones;  // T
  std::vector<uint8_t> agentview;      // T x H x W x 3, as stored (upside down)
  std::vector<uint8_t> eye_in_hand;
};

struct LiberoFile {
  std::string language = "put the black bowl on the plate";
  int32_t width = 32, height = 32;
  std::string image_convention = "opengl";  // data@macros_image_convention (LIBERO's default)
  std::map<int64_t, LiberoDemo> demos;  // demo number -> demo
};

// `num_demos` demos numbered 0.. of `steps` steps. Demo 0 has no-op actions at steps 3 and 4
// (zero motion, gripper unchanged) and a zero-motion gripper change at step 6; demo 1 starts with
// a no-op. Gripper action -1 (open) before step 6, +1 (close) from step 6.
LiberoFile MakeSyntheticLibero(int num_demos, int64_t steps);
// The stored pixel (t, y, x, c) of camera `cam` (0 agentview, 1 eye_in_hand) of demo `demo`.
uint8_t SyntheticPixel(int64_t demo, int cam, int64_t t, int y, int x, int c);

Status WriteLiberoFile(const std::string& path, const LiberoFile& file);

}  // namespace lastcot::h5test
