# lastcot_last0: the LaST0 drop-in export (JSON sample list, PNG frames, .npy clouds, statistics in
# LaST0's layout), written by the assemble stage (assemble.writers: [last0]).
add_library(lastcot_last0 last0_export.cc)
target_include_directories(lastcot_last0 PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_last0 PUBLIC lastcot_pipeline PRIVATE lastcot_webdataset ${OpenCV_LIBS})
