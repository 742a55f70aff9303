# The pointcloud stage: metric depth -> cleaned, coloured world-frame clouds -> FPS samples.
#   lastcot_pointcloud: the algorithms (back-projection, cleaning with PCL, colour, fusion, FPS,
#                       inspection files); no workspace I/O.
#   lastcot_pointcloud_stage: the stage (workspace I/O), used by tools/lastcot-pointcloud.
# PCL headers stay in .cc files (they compile slowly); OctoMap fusion is synthetic/'s
# lastcot_pointcloud_fusion (../fusion.cc).
# Debian 12's VTK config (pulled in by PCL's io component) names the target MPI::MPI_C without
# looking for MPI, and FindMPI's C component needs the C language, which this project does not
# enable. Nothing here uses VTK or MPI, so an empty stand-in target satisfies the config.
if(NOT TARGET MPI::MPI_C)
  add_library(MPI::MPI_C INTERFACE IMPORTED)
endif()
find_package(PCL 1.10 QUIET COMPONENTS common io filters kdtree search)
if(NOT PCL_FOUND)
  message(WARNING "pointcloud: PCL not found (apt-get install libpcl-dev); stage not built")
  return()
endif()
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs imgproc)

add_library(lastcot_pointcloud backproject.cc fps.cc options.cc pointcloud.cc pcl_clean.cc
            inspect.cc)
target_include_directories(lastcot_pointcloud PUBLIC ${LASTCOT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/../..)
target_include_directories(lastcot_pointcloud SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(lastcot_pointcloud PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(lastcot_pointcloud
  PUBLIC lastcot_pipeline lastcot_image lastcot_pointcloud_fusion protobuf::libprotobuf
  PRIVATE ${PCL_LIBRARIES} opencv_core opencv_imgproc)
# FPS distances and the back-projection: plain multiply-then-add, so results do not depend on
# whether the compiler fuses them (reproducible against NumPy references).
set_source_files_properties(fps.cc backproject.cc PROPERTIES COMPILE_OPTIONS -ffp-contract=off)

add_library(lastcot_pointcloud_stage pointcloud_stage.cc)
target_link_libraries(lastcot_pointcloud_stage PUBLIC lastcot_pipeline PRIVATE lastcot_pointcloud)

# Synthetic scenes and lastcot_pointcloud_fusion (owned separately; needs lastcot_pointcloud).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/synthetic/CMakeLists.txt)
  add_subdirectory(synthetic)
endif()

# Unit tests (RLBench / PCL ground truth skip without ../shared/data).
lastcot_test(pointcloud_test SOURCES backproject_test.cc fps_test.cc pointcloud_test.cc
             LIBS lastcot_pointcloud lastcot_pickle opencv_core opencv_imgcodecs ${PCL_LIBRARIES})
if(TARGET pointcloud_test)
  target_include_directories(pointcloud_test SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(pointcloud_test PRIVATE ${PCL_DEFINITIONS})
endif()
# End to end: the real executables (lastcot-ingest, -keyframes, -pointcloud) on the RLBench sample.
lastcot_test(pointcloud_stage_test SOURCES pointcloud_stage_test.cc
             LIBS lastcot_pointcloud lastcot_pipeline opencv_core opencv_imgcodecs)
if(TARGET pointcloud_stage_test)
  add_dependencies(pointcloud_stage_test lastcot-ingest lastcot-keyframes lastcot-pointcloud)
endif()
