# The encode stage: frozen-encoder latents on libtorch (TorchScript files from
# tools/export_encoders.py).
#   lastcot_encode:       preprocessing (PIL-exact resize, Janus / SigLIP processors), Uni3D
#                         grouping, the TorchScript wrapper; no workspace I/O.
#   lastcot_encode_stage: the stage, used by tools/lastcot-encode and lastcot-run.
# Dependencies are libtorch, the pipeline core and OpenCV's image codecs only, so the stage also
# builds against PyTorch's own CMake package on a CUDA machine:
#   cmake -DLASTCOT_COMPONENTS=encode \
#         -DCMAKE_PREFIX_PATH=$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')
find_package(Torch QUIET)
if(NOT Torch_FOUND)
  message(WARNING "encode: libtorch not found (apt-get install libtorch-dev); stage not built")
  return()
endif()
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs imgproc)

include(${CMAKE_CURRENT_SOURCE_DIR}/preprocess.cmake)
add_library(lastcot_encode options.cc group.cc torch_module.cc ${LASTCOT_ENCODE_PREPROCESS_SOURCES})
target_link_libraries(lastcot_encode PUBLIC lastcot_pipeline ${TORCH_LIBRARIES} opencv_core
                      opencv_imgcodecs opencv_imgproc)
# Grouping distances and preprocessing: plain multiply-then-add, so the results do not depend on
# whether the compiler fuses them (they are compared bit for bit with the Python references).
# (preprocess.cmake sets preprocess.cc's own options.)
set_source_files_properties(group.cc PROPERTIES COMPILE_OPTIONS -ffp-contract=off)

add_library(lastcot_encode_stage encode_stage.cc)
target_link_libraries(lastcot_encode_stage PUBLIC lastcot_pipeline PRIVATE lastcot_encode)

# Tests need the .npy decoder (webdataset) and, end to end, the other stages' executables; a
# build of only this stage (-DLASTCOT_COMPONENTS=encode) skips them.
if(TARGET lastcot_webdataset)
  lastcot_test(encode_test SOURCES group_test.cc torch_module_test.cc
               ${LASTCOT_ENCODE_PREPROCESS_TESTS} LIBS lastcot_encode lastcot_webdataset)
endif()
# (the stages after this folder are not defined yet: ask the component list)
set(_with_ingest TRUE)
if(LASTCOT_COMPONENTS AND NOT "ingest" IN_LIST LASTCOT_COMPONENTS)
  set(_with_ingest FALSE)
endif()
if(TARGET lastcot_webdataset AND TARGET lastcot_rlds AND _with_ingest)
  lastcot_test(encode_stage_test SOURCES encode_stage_test.cc
               LIBS lastcot_encode lastcot_pipeline lastcot_rlds lastcot_webdataset)
endif()
if(TARGET encode_stage_test)
  add_dependencies(encode_stage_test lastcot-ingest lastcot-keyframes lastcot-encode lastcot-run)
  # lastcot-pointcloud exists only once tools/ is configured, and only with PCL.
  function(_lastcot_encode_test_pointcloud)
    if(TARGET lastcot-pointcloud)
      add_dependencies(encode_stage_test lastcot-pointcloud)
    endif()
  endfunction()
  cmake_language(DEFER DIRECTORY ${CMAKE_SOURCE_DIR} CALL _lastcot_encode_test_pointcloud)
endif()
