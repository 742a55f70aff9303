# The calibrate stage: every camera registered to the robot from the robot itself (docs/calibrate.md).
#   lastcot_calibrate_register: robust point-to-plane registration of depth to the posed robot
#                               surface (Ceres, PCL's k-d tree); no workspace I/O.
#   lastcot_calibrate_math: robot-world hand-eye, time offset by cross-correlation.
#   lastcot_calibrate: the per-episode calibration; lastcot_calibrate_stage: the stage.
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
# Its tests ray cast stages/pointcloud/synthetic's scenes, so they are cross-cutting tests:
# tests/calibrate/.

# lastcot_calibrate_math: robot-world hand-eye (hand_eye.h) and the time offset between streams
# (time_offset.h). No workspace I/O, no OpenCV.
find_package(Eigen3 REQUIRED NO_MODULE)
add_library(lastcot_calibrate_math hand_eye.cc time_offset.cc)
target_include_directories(lastcot_calibrate_math PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_calibrate_math PUBLIC lastcot_pipeline PRIVATE Ceres::ceres Eigen3::Eigen)

lastcot_test(time_offset_test SOURCES time_offset_test.cc LIBS lastcot_calibrate_math)
# hand_eye_test: OpenCV's calibrateRobotWorldHandEye is the independent check of the linear start;
# the RLBench part (forward kinematics of the shared Panda URDF) needs formats/urdf and
# formats/rlbench, and skips when ../shared/data is absent.
find_package(OpenCV REQUIRED COMPONENTS core calib3d)
if(TARGET lastcot_kinematics AND TARGET lastcot_rlbench)
  lastcot_test(hand_eye_test SOURCES hand_eye_test.cc
               LIBS lastcot_calibrate_math lastcot_kinematics lastcot_rlbench opencv_calib3d
                    Ceres::ceres Eigen3::Eigen)
else()
  message(WARNING "calibrate: formats/urdf or formats/rlbench not configured; hand_eye_test not built")
endif()

# The per-episode calibration (robot model, frame choice, verdicts, overlays) and the stage.
if(TARGET lastcot_robot_model)
  find_package(OpenCV REQUIRED COMPONENTS core imgcodecs imgproc)
  find_package(Eigen3 REQUIRED NO_MODULE)
  add_library(lastcot_calibrate options.cc calibrate.cc)
  target_link_libraries(lastcot_calibrate
    PUBLIC lastcot_calibrate_register lastcot_calibrate_math lastcot_robot_model lastcot_pipeline
    PRIVATE lastcot_image opencv_core opencv_imgcodecs opencv_imgproc Eigen3::Eigen)
  add_library(lastcot_calibrate_stage calibrate_stage.cc)
  target_link_libraries(lastcot_calibrate_stage PUBLIC lastcot_pipeline PRIVATE lastcot_calibrate)
else()
  message(WARNING "calibrate: formats/urdf's robot model not configured; stage not built")
endif()
