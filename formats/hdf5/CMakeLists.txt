# lastcot_hdf5: the HDF5 readers, robomimic / LIBERO and teleop (ALOHA, RoboMIND), on Debian's
# HDF5 C++ API (hdf5_access.h: all calls behind one mutex, the serial build is not thread-safe).
enable_language(C)  # FindHDF5 test-compiles a C file for the C component
find_package(HDF5 REQUIRED COMPONENTS C CXX)
add_library(lastcot_hdf5 hdf5_access.cc robomimic_reader.cc teleop_reader.cc)
# Forward kinematics for joint-space teleop recordings (formats/urdf: urdfdom + orocos-KDL), when
# that component is configured.
if(NOT LASTCOT_COMPONENTS OR "urdf" IN_LIST LASTCOT_COMPONENTS)
  target_link_libraries(lastcot_hdf5 PRIVATE lastcot_kinematics)
  target_compile_definitions(lastcot_hdf5 PRIVATE LASTCOT_HAVE_KINEMATICS)
endif()
target_link_libraries(lastcot_hdf5 PUBLIC lastcot_pipeline lastcot_image PRIVATE ${HDF5_LIBRARIES} opencv_core)
target_include_directories(lastcot_hdf5 PUBLIC ${LASTCOT_SOURCE_DIR} ${HDF5_INCLUDE_DIRS})
target_compile_definitions(lastcot_hdf5 PUBLIC ${HDF5_DEFINITIONS})

# Writes small HDF5 files in LIBERO's layout for the tests (synthetic data, never shipped).
add_library(lastcot_hdf5_testing STATIC hdf5_test_writer.cc)
target_link_libraries(lastcot_hdf5_testing PUBLIC ${HDF5_LIBRARIES} lastcot_pipeline)
target_include_directories(lastcot_hdf5_testing PUBLIC ${LASTCOT_SOURCE_DIR} ${HDF5_INCLUDE_DIRS})

lastcot_test(hdf5_access_test SOURCES hdf5_access_test.cc LIBS lastcot_hdf5 ${HDF5_LIBRARIES} ${OpenCV_LIBS})
lastcot_test(robomimic_reader_test SOURCES robomimic_reader_test.cc
             LIBS lastcot_hdf5 lastcot_hdf5_testing ${HDF5_LIBRARIES} ${OpenCV_LIBS})
# CreateReader("teleop", ...) goes through the registry (formats/registry, lastcot_formats).
lastcot_test(teleop_reader_test SOURCES teleop_reader_test.cc
             LIBS lastcot_formats lastcot_hdf5_testing ${HDF5_LIBRARIES} ${OpenCV_LIBS})
if(TARGET teleop_reader_test AND (NOT LASTCOT_COMPONENTS OR "urdf" IN_LIST LASTCOT_COMPONENTS))
  target_link_libraries(teleop_reader_test PRIVATE lastcot_kinematics)
  target_compile_definitions(teleop_reader_test PRIVATE LASTCOT_HAVE_KINEMATICS)
endif()
if(TARGET robomimic_reader_test)
  # The LIBERO recipe end to end needs the executables (defined later, in tools/).
  function(_lastcot_hdf5_test_tools)
    foreach(_t lastcot-run lastcot-encode lastcot-ingest)
      if(TARGET ${_t})
        add_dependencies(robomimic_reader_test ${_t})
      endif()
    endforeach()
  endfunction()
  cmake_language(DEFER DIRECTORY ${CMAKE_SOURCE_DIR} CALL _lastcot_hdf5_test_tools)
endif()

# Benchmark (not a test): tools/bench/bench_hdf5_ingest.cc, driven by tools/bench/bench_hdf5_ingest.py.
if(LASTCOT_BUILD_BENCH)
  add_executable(bench_hdf5_ingest ${LASTCOT_SOURCE_DIR}/tools/bench/bench_hdf5_ingest.cc)
  target_link_libraries(bench_hdf5_ingest PRIVATE lastcot_hdf5 lastcot_hdf5_testing ${HDF5_LIBRARIES})
  set_target_properties(bench_hdf5_ingest PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tools)
endif()
