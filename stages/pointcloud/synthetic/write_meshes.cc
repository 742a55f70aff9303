// Writes the shipped synthetic meshes from the generators in scene.h:
//   synthetic_write_meshes DIR   -> DIR/box.ply, DIR/sphere.obj, DIR/table_scene.obj
#include <cstdio>
#include <string>

#include "stages/pointcloud/synthetic/scene.h"

using namespace lastcot::pointcloud::synthetic;

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s DIR\n", argv[0]);
    return 2;
  }
  const std::string dir = argv[1];
  const lastcot::Status statuses[] = {
      WritePly(MakeBox({0, 0, 0.1}, {0.1, 0.075, 0.1}), dir + "/box.ply"),
      WriteObj(MakeIcosphere({0, 0, 0}, 0.1, 3), dir + "/sphere.obj"),
      WriteObj(MakeTableScene(), dir + "/table_scene.obj"),
  };
  for (const auto& s : statuses) {
    if (!s.ok()) {
      std::fprintf(stderr, "%s\n", s.ToString().c_str());
      return 1;
    }
  }
  return 0;
}
