# The calibrate stage (issue 17): the camera and the robot base registered to each other on real
# data, and the time offset between the streams.
find_package(Ceres 2.1 QUIET)
if(NOT Ceres_FOUND)
  message(WARNING "calibrate: Ceres not found (apt-get install libceres-dev); stage not built")
  return()
endif()
# Debian's Ceres config links ATLAS's libf77blas and libatlas; the generic BLAS / LAPACK serve
# Ceres as well, and ATLAS must not reach an executable that also links libtorch (its sgemm_
# would serve libtorch's products; stages/geometry/CMakeLists.txt). The imported targets are per
# directory, so the filter is repeated here.
get_target_property(_ceres_libs Ceres::ceres INTERFACE_LINK_LIBRARIES)
if(_ceres_libs)
  list(FILTER _ceres_libs EXCLUDE REGEX "libf77blas|libatlas")
  set_property(TARGET Ceres::ceres PROPERTY INTERFACE_LINK_LIBRARIES "${_ceres_libs}")
endif()
foreach(_t BLAS::BLAS LAPACK::LAPACK)
  if(TARGET ${_t})
    get_target_property(_l ${_t} INTERFACE_LINK_LIBRARIES)
    if(_l)
      list(FILTER _l EXCLUDE REGEX "libf77blas|libatlas")
      set_property(TARGET ${_t} PROPERTY INTERFACE_LINK_LIBRARIES "${_l}")
    endif()
  endif()
endforeach()

# ---- lastcot_calibrate_math (helper calib-math): robot-world hand-eye (hand_eye.h) and the
# ---- time offset between streams (time_offset.h). No workspace I/O, no OpenCV.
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
# ---- end lastcot_calibrate_math
