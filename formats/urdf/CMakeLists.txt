# lastcot_kinematics: forward kinematics of a URDF chain (urdfdom -> kdl_parser -> KDL), plus the
# rotation/Euler/delta-EE conventions. Debian 12 packages: liburdfdom-dev, liborocos-kdl-dev,
# libkdl-parser-dev, libeigen3-dev, libtinyxml2-dev (pulled in by urdfdom), libconsole-bridge-dev.
find_package(urdfdom REQUIRED)     # /usr/lib/x86_64-linux-gnu/urdfdom/cmake, imported targets
find_package(orocos_kdl REQUIRED)  # sets orocos_kdl_LIBRARIES (plain name) and Eigen's include dir
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(tinyxml2 REQUIRED)
find_package(console_bridge REQUIRED)
# Debian's kdl_parserConfig.cmake is catkin-generated: it find_package()s urdf -> pluginlib ->
# ament_cmake_core, which runs a Python helper needing the ament_package module and fails the
# configure. The library itself is plain (header + one .so), so we locate it directly instead.
find_path(KDL_PARSER_INCLUDE_DIR kdl_parser/kdl_parser.hpp REQUIRED)
find_library(KDL_PARSER_LIBRARY kdl_parser REQUIRED)

# urdf_parse.cc: the one urdfdom parse (and console_bridge capture) that robot_model.cc shares.
add_library(lastcot_kinematics kinematics.cc urdf_parse.cc)
target_include_directories(lastcot_kinematics PUBLIC ${LASTCOT_SOURCE_DIR})
target_include_directories(lastcot_kinematics SYSTEM PRIVATE ${KDL_PARSER_INCLUDE_DIR}
                           ${orocos_kdl_INCLUDE_DIRS})
target_link_libraries(lastcot_kinematics
  PUBLIC lastcot_pipeline
  PRIVATE ${KDL_PARSER_LIBRARY} ${orocos_kdl_LIBRARIES} urdfdom::urdfdom_model
          tinyxml2::tinyxml2 console_bridge::console_bridge Eigen3::Eigen)

lastcot_test(kinematics_test SOURCES kinematics_test.cc LIBS lastcot_kinematics Eigen3::Eigen)

# lastcot_robot_model: a URDF's visual meshes (assimp: Collada, STL, OBJ, ...; Debian 12
# libassimp-dev) in their link frames, the forward kinematics of every link (the KDL tree), and
# area-weighted surface samples: the robot that camera calibration registers depth against.
find_package(assimp REQUIRED)
add_library(lastcot_robot_model robot_model.cc)
target_include_directories(lastcot_robot_model SYSTEM PRIVATE ${KDL_PARSER_INCLUDE_DIR}
                           ${orocos_kdl_INCLUDE_DIRS})
target_link_libraries(lastcot_robot_model
  PUBLIC lastcot_pipeline
  PRIVATE lastcot_kinematics ${KDL_PARSER_LIBRARY} ${orocos_kdl_LIBRARIES} urdfdom::urdfdom_model
          console_bridge::console_bridge Eigen3::Eigen assimp::assimp)

lastcot_test(robot_model_test SOURCES robot_model_test.cc
             LIBS lastcot_robot_model lastcot_kinematics Eigen3::Eigen)
