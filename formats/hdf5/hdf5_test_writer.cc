#include "formats/hdf5/hdf5_test_writer.h"

namespace lastcot::h5test {

H5::FloatType Float16Type() {
  H5::FloatType t(H5::PredType::IEEE_F32LE);
  t.setFields(15, 10, 5, 0, 10);
  t.setSize(2);
  t.setEbias(15);
  return t;
}

H5::EnumType BoolType() {
  H5::EnumType t(H5::PredType::NATIVE_INT8);
  int8_t f = 0, tr = 1;
  t.insert("FALSE", &f);
  t.insert("TRUE", &tr);
  return t;
}

void WriteNumbers(H5::Group& g, const std::string& name, const std::vector<hsize_t>& dims,
                  const std::vector<double>& values, const H5::DataType& file_type) {
  H5::DataSpace space(static_cast<int>(dims.size()), dims.data());
  H5::DataSet ds = g.createDataSet(name, file_type, space);
  if (!values.empty()) ds.write(values.data(), H5::PredType::NATIVE_DOUBLE);
}

void WriteBools(H5::Group& g, const std::string& name, const std::vector<hsize_t>& dims,
                const std::vector<int8_t>& values) {
  H5::DataSpace space(static_cast<int>(dims.size()), dims.data());
  H5::EnumType t = BoolType();
  H5::DataSet ds = g.createDataSet(name, t, space);
  if (!values.empty()) ds.write(values.data(), t);
}

void WriteBytes(H5::Group& g, const std::string& name, const std::vector<hsize_t>& dims,
                const std::vector<uint8_t>& values) {
  H5::DataSpace space(static_cast<int>(dims.size()), dims.data());
  H5::DataSet ds = g.createDataSet(name, H5::PredType::STD_U8LE, space);
  if (!values.empty()) ds.write(values.data(), H5::PredType::NATIVE_UINT8);
}

void WriteVlenBytes(H5::Group& g, const std::string& name, const std::vector<std::string>& rows) {
  hsize_t n = rows.size();
  H5::DataSpace space(1, &n);
  H5::VarLenType t(H5::PredType::STD_U8LE);
  H5::VarLenType mem(H5::PredType::NATIVE_UINT8);
  H5::DataSet ds = g.createDataSet(name, t, space);
  std::vector<hvl_t> buf(n);
  for (size_t i = 0; i < n; ++i) {
    buf[i].len = rows[i].size();
    buf[i].p = const_cast<char*>(rows[i].data());
  }
  if (n > 0) ds.write(buf.data(), mem);
}

void WriteNumbersAttr(H5::H5Object& obj, const std::string& name,
                      const std::vector<double>& values) {
  hsize_t n = values.size();
  H5::Attribute a = obj.createAttribute(name, H5::PredType::IEEE_F64LE, H5::DataSpace(1, &n));
  a.write(H5::PredType::NATIVE_DOUBLE, values.data());
}

namespace {
H5::Group MakeGroupsUnder(H5::Group& g, const std::string& path) {
  const size_t slash = path.find('/');
  const std::string part = path.substr(0, slash);
  const std::string rest = slash == std::string::npos ? "" : path.substr(slash + 1);
  if (part.empty()) return rest.empty() ? g.openGroup(".") : MakeGroupsUnder(g, rest);
  H5::Group child = g.nameExists(part) ? g.openGroup(part) : g.createGroup(part);
  return rest.empty() ? child : MakeGroupsUnder(child, rest);
}
}  // namespace

H5::Group MakeGroups(H5::Group& root, const std::string& path) {
  // openGroup("/"), not a copy: copying an H5File into a Group slices off the file's id.
  H5::Group top = root.openGroup("/");
  return MakeGroupsUnder(top, path);
}

void WriteStringAttr(H5::H5Object& obj, const std::string& name, const std::string& value) {
  H5::StrType t(H5::PredType::C_S1, H5T_VARIABLE);
  t.setCset(H5T_CSET_UTF8);
  H5::Attribute a = obj.createAttribute(name, t, H5::DataSpace(H5S_SCALAR));
  a.write(t, value);
}

void WriteInt64Attr(H5::H5Object& obj, const std::string& name, int64_t value) {
  H5::Attribute a =
      obj.createAttribute(name, H5::PredType::STD_I64LE, H5::DataSpace(H5S_SCALAR));
  a.write(H5::PredType::NATIVE_INT64, &value);
}

void WriteBoolAttr(H5::H5Object& obj, const std::string& name, bool value) {
  H5::EnumType t = BoolType();
  H5::Attribute a = obj.createAttribute(name, t, H5::DataSpace(H5S_SCALAR));
  int8_t v = value ? 1 : 0;
  a.write(t, &v);
}

uint8_t SyntheticPixel(int64_t demo, int cam, int64_t t, int y, int x, int c) {
  return static_cast<uint8_t>((t * 7 + y * 3 + x * 5 + c * 50 + cam * 100 + demo * 11) % 256);
}

LiberoFile MakeSyntheticLibero(int num_demos, int64_t steps) {
  LiberoFile f;
  for (int d = 0; d < num_demos; ++d) {
    LiberoDemo m;
    m.steps = steps;
    for (int64_t t = 0; t < steps; ++t) {
      const double gripper = t < 6 ? -1.0 : 1.0;
      bool zero_motion = (d == 0 && (t == 3 || t == 4 || t == 6)) || (d == 1 && t == 0);
      for (int i = 0; i < 6; ++i) {
        m.actions.push_back(zero_motion ? 0.0 : 0.01 * (t + 1) * (i % 2 ? -1 : 1) + 0.001 * i + d);
      }
      m.actions.push_back(gripper);
      for (int i = 0; i < 3; ++i) m.ee_pos.push_back(0.1 * t + 0.01 * i + d);
      for (int i = 0; i < 3; ++i) m.ee_ori.push_back(3.0 - 0.05 * t + 0.2 * i);
      m.gripper_states.push_back(t < 6 ? 0.039 : 0.01);
      m.gripper_states.push_back(t < 6 ? -0.039 : -0.01);
      for (int i = 0; i < 7; ++i) m.joint_states.push_back(0.3 * i - 0.01 * t);
      m.rewards.push_back(t + 1 == steps ? 1.0 : 0.0);
      m.dones.push_back(t + 1 == steps ? 1.0 : 0.0);
      for (int cam = 0; cam < 2; ++cam) {
        std::vector<uint8_t>& img = cam == 0 ? m.agentview : m.eye_in_hand;
        for (int y = 0; y < f.height; ++y)
          for (int x = 0; x < f.width; ++x)
            for (int c = 0; c < 3; ++c) img.push_back(SyntheticPixel(d, cam, t, y, x, c));
      }
    }
    f.demos[d] = std::move(m);
  }
  return f;
}

Status WriteLiberoFile(const std::string& path, const LiberoFile& file) {
  try {
    H5::H5File h(path, H5F_ACC_TRUNC);
    H5::Group data = h.createGroup("data");
    WriteStringAttr(data, "env_name", "Libero_Tabletop_Manipulation");
    WriteStringAttr(data, "problem_info",
                    "{\"problem_name\": \"libero_tabletop_manipulation\", \"domain_name\": "
                    "\"robosuite\", \"language_instruction\": \"" +
                        file.language + "\"}");
    WriteStringAttr(data, "env_args",
                    "{\"type\": 1, \"env_name\": \"Libero_Tabletop_Manipulation\", "
                    "\"problem_name\": \"libero_tabletop_manipulation\", \"bddl_file\": "
                    "\"synthetic.bddl\", \"env_kwargs\": {\"robots\": [\"Panda\"], "
                    "\"control_freq\": 20, \"camera_heights\": " +
                        std::to_string(file.height) + ", \"camera_widths\": " +
                        std::to_string(file.width) + "}}");
    WriteStringAttr(data, "bddl_file_name", "synthetic.bddl");
    WriteStringAttr(data, "macros_image_convention", file.image_convention);
    int64_t total = 0;
    for (const auto& [n, d] : file.demos) total += d.steps;
    WriteInt64Attr(data, "total", total);
    for (const auto& [n, d] : file.demos) {
      const hsize_t T = static_cast<hsize_t>(d.steps);
      H5::Group g = data.createGroup("demo_" + std::to_string(n));
      WriteInt64Attr(g, "num_samples", d.steps);
      WriteStringAttr(g, "model_file", "<mujoco/>");
      WriteNumbers(g, "actions", {T, 7}, d.actions);
      WriteNumbers(g, "rewards", {T}, d.rewards, H5::PredType::STD_U8LE);
      WriteNumbers(g, "dones", {T}, d.dones, H5::PredType::STD_U8LE);
      std::vector<double> states(d.steps * 9);
      for (size_t i = 0; i < states.size(); ++i) states[i] = 0.5 * i;
      WriteNumbers(g, "states", {T, 9}, states);
      std::vector<double> robot_states;
      for (int64_t t = 0; t < d.steps; ++t) {
        for (int i = 0; i < 2; ++i) robot_states.push_back(d.gripper_states[t * 2 + i]);
        for (int i = 0; i < 3; ++i) robot_states.push_back(d.ee_pos[t * 3 + i]);
        for (int i = 0; i < 4; ++i) robot_states.push_back(i == 3 ? 1.0 : 0.0);
      }
      WriteNumbers(g, "robot_states", {T, 9}, robot_states);
      H5::Group obs = g.createGroup("obs");
      const hsize_t H = file.height, W = file.width;
      WriteBytes(obs, "agentview_rgb", {T, H, W, 3}, d.agentview);
      WriteBytes(obs, "eye_in_hand_rgb", {T, H, W, 3}, d.eye_in_hand);
      WriteNumbers(obs, "gripper_states", {T, 2}, d.gripper_states);
      WriteNumbers(obs, "joint_states", {T, 7}, d.joint_states);
      WriteNumbers(obs, "ee_pos", {T, 3}, d.ee_pos);
      WriteNumbers(obs, "ee_ori", {T, 3}, d.ee_ori);
      std::vector<double> ee_states;
      for (int64_t t = 0; t < d.steps; ++t) {
        for (int i = 0; i < 3; ++i) ee_states.push_back(d.ee_pos[t * 3 + i]);
        for (int i = 0; i < 3; ++i) ee_states.push_back(d.ee_ori[t * 3 + i]);
      }
      WriteNumbers(obs, "ee_states", {T, 6}, ee_states);
    }
  } catch (const H5::Exception& e) {
    return IoError(path + ": " + e.getDetailMsg());
  }
  return Status::Ok();
}

}  // namespace lastcot::h5test
