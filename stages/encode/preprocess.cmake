# Image preprocessing for the vision encoders (preprocess.h): Pillow-exact resize, Janus / SigLIP
# processors. Included by this folder's CMakeLists.txt:
#   include(${CMAKE_CURRENT_SOURCE_DIR}/preprocess.cmake)
#   add_library(... ${LASTCOT_ENCODE_PREPROCESS_SOURCES})       # links opencv_core
#   lastcot_test(encode_preprocess_test SOURCES ${LASTCOT_ENCODE_PREPROCESS_TESTS}
#                LIBS ... lastcot_pipeline opencv_imgcodecs opencv_imgproc)  # imgproc: cv::resize
set(LASTCOT_ENCODE_PREPROCESS_SOURCES preprocess.cc)
set(LASTCOT_ENCODE_PREPROCESS_TESTS preprocess_test.cc)
# The coefficients and the float normalisation must equal Pillow's / numpy's to the bit: no
# fused multiply-add. GCC 12 at -O2 vectorises only what its "very cheap" cost model accepts; with
# the dynamic model the vertical resampling pass runs ~2.5x faster (0.7 -> 0.25 ms for 640x480 ->
# 640x288). A CMakeLists that sets preprocess.cc's COMPILE_OPTIONS itself should use this list.
set(LASTCOT_ENCODE_PREPROCESS_COMPILE_OPTIONS -ffp-contract=off
    $<$<CXX_COMPILER_ID:GNU>:-fvect-cost-model=dynamic>)
set_source_files_properties(preprocess.cc PROPERTIES
  COMPILE_OPTIONS "${LASTCOT_ENCODE_PREPROCESS_COMPILE_OPTIONS}")
