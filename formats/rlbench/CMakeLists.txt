# lastcot_rlbench: the RLBench demo reader (low_dim_obs.pkl through the safe unpickler, PNGs).
add_library(lastcot_rlbench rlbench_reader.cc)
target_link_libraries(lastcot_rlbench PUBLIC lastcot_pickle lastcot_pipeline lastcot_image PRIVATE opencv_core)
target_include_directories(lastcot_rlbench PUBLIC ${LASTCOT_SOURCE_DIR})

lastcot_test(rlbench_reader_test SOURCES rlbench_reader_test.cc LIBS lastcot_rlbench)
