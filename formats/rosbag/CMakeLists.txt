# lastcot_rosbag: the ROS1 bag reader (RealSense recordings), on Debian's rosbag_storage
# (librosbag-storage-dev, pulled in by librosbag-dev). The catkin/ament CMake configs Debian ships
# for these packages run Python and drag in the ROS build system, so the libraries and header
# folders are found directly. rosbag/bag.h includes pluginlib, whose ROS 2 style headers live one
# folder down (/usr/include/<pkg>/<pkg>/...).
set(_lastcot_ros_libs rosbag_storage roslz4 rostime cpp_common roscpp_serialization console_bridge
    class_loader boost_filesystem)
set(LASTCOT_ROS_LIBRARIES "")
foreach(_lib ${_lastcot_ros_libs})
  find_library(LASTCOT_ROS_LIB_${_lib} NAMES ${_lib} REQUIRED)
  list(APPEND LASTCOT_ROS_LIBRARIES ${LASTCOT_ROS_LIB_${_lib}})
endforeach()
set(LASTCOT_ROS_INCLUDE_DIRS "")
foreach(_hdr rosbag/bag.h ros/serialization.h pluginlib/class_loader.hpp
             class_loader/class_loader.hpp rcpputils/shared_library.hpp rcutils/types.h
             ament_index_cpp/get_package_prefix.hpp)
  string(MAKE_C_IDENTIFIER ${_hdr} _id)
  get_filename_component(_pkg ${_hdr} DIRECTORY)
  find_path(LASTCOT_ROS_INC_${_id} ${_hdr} PATH_SUFFIXES ${_pkg} REQUIRED)
  list(APPEND LASTCOT_ROS_INCLUDE_DIRS ${LASTCOT_ROS_INC_${_id}})
endforeach()
list(REMOVE_DUPLICATES LASTCOT_ROS_INCLUDE_DIRS)

add_library(lastcot_rosbag rosbag_reader.cc)
target_include_directories(lastcot_rosbag PUBLIC ${LASTCOT_SOURCE_DIR})
target_include_directories(lastcot_rosbag SYSTEM PRIVATE ${LASTCOT_ROS_INCLUDE_DIRS})
target_link_libraries(lastcot_rosbag PUBLIC lastcot_pipeline
                      PRIVATE lastcot_image opencv_core ${LASTCOT_ROS_LIBRARIES})

if(LASTCOT_BUILD_TESTS)
  # Test bags written with Debian's real sensor_msgs / geometry_msgs / std_msgs types. Their
  # generated headers use std::allocator<void>::rebind, removed in C++20: this helper is C++17
  # (its interface is plain std types).
  add_library(lastcot_rosbag_testbags STATIC rosbag_test_bags.cc)
  set_target_properties(lastcot_rosbag_testbags PROPERTIES CXX_STANDARD 17)
  target_include_directories(lastcot_rosbag_testbags PUBLIC ${LASTCOT_SOURCE_DIR})
  target_include_directories(lastcot_rosbag_testbags SYSTEM PRIVATE ${LASTCOT_ROS_INCLUDE_DIRS})
  target_link_libraries(lastcot_rosbag_testbags PRIVATE ${LASTCOT_ROS_LIBRARIES})
endif()
lastcot_test(rosbag_reader_test SOURCES rosbag_reader_test.cc
             LIBS lastcot_rosbag lastcot_rosbag_testbags ${OpenCV_LIBS})
