# The calibrate stage: every camera registered to the robot from the robot itself (docs/calibrate.md).
#   lastcot_calibrate_register: robust point-to-plane registration of depth to the posed robot
#                               surface (Ceres, PCL's k-d tree); no workspace I/O.
lastcot_find_ceres()
if(NOT Ceres_FOUND)
  message(WARNING "calibrate: Ceres not found (apt-get install libceres-dev); stage not built")
  return()
endif()
if(NOT TARGET MPI::MPI_C)  # see stages/pointcloud/CMakeLists.txt (Debian's VTK config)
  add_library(MPI::MPI_C INTERFACE IMPORTED)
endif()
find_package(PCL 1.10 QUIET COMPONENTS common kdtree)
if(NOT PCL_FOUND)
  message(WARNING "calibrate: PCL not found (apt-get install libpcl-dev); stage not built")
  return()
endif()

add_library(lastcot_calibrate_register register.cc)
target_include_directories(lastcot_calibrate_register PUBLIC ${LASTCOT_SOURCE_DIR})
target_include_directories(lastcot_calibrate_register SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(lastcot_calibrate_register PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(lastcot_calibrate_register
  PUBLIC lastcot_pipeline PRIVATE Ceres::ceres ${PCL_LIBRARIES})

# Uses the synthetic scenes of stages/pointcloud/synthetic (ray-cast depth) when configured.
if(NOT LASTCOT_COMPONENTS OR "pointcloud" IN_LIST LASTCOT_COMPONENTS)
  lastcot_test(calibrate_register_test SOURCES register_test.cc
               LIBS lastcot_calibrate_register lastcot_synthetic_scenes)
endif()
