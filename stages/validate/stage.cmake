# The stage itself (included by CMakeLists.txt once validate_stage.cc exists).
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs imgproc)
add_library(lastcot_validate_stage checks.cc validate_stage.cc)
target_include_directories(lastcot_validate_stage PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_validate_stage PUBLIC lastcot_pipeline lastcot_image
                      PRIVATE lastcot_validate_report lastcot_validate_diagnostics opencv_core opencv_imgproc)

lastcot_test(checks_test SOURCES checks_test.cc LIBS lastcot_validate_stage ${OpenCV_LIBS})
# End to end on the Bridge / RLBench samples and on defect-injected teleop files.
lastcot_test(validate_stage_test SOURCES validate_stage_test.cc
             LIBS lastcot_validate_stage lastcot_hdf5_testing ${HDF5_LIBRARIES} ${OpenCV_LIBS})
if(TARGET validate_stage_test)
  function(_lastcot_validate_test_tools)
    foreach(_t lastcot-run lastcot-validate)
      if(TARGET ${_t})
        add_dependencies(validate_stage_test ${_t})
      endif()
    endforeach()
  endfunction()
  cmake_language(DEFER DIRECTORY ${CMAKE_SOURCE_DIR} CALL _lastcot_validate_test_tools)
endif()
