# lastcot_last0: the LaST0 drop-in export (JSON sample list, PNG frames, .npy clouds, statistics in
# LaST0's layout), written by the assemble stage (assemble.writers: [last0]).
add_library(lastcot_last0 last0_export.cc)
target_include_directories(lastcot_last0 PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_last0 PUBLIC lastcot_pipeline lastcot_image PRIVATE lastcot_webdataset opencv_core)

lastcot_test(last0_export_test SOURCES last0_export_test.cc LIBS lastcot_last0 ${OpenCV_LIBS})
if(TARGET last0_export_test)
  # The end-to-end case runs lastcot-run (defined later, in tools/).
  function(_lastcot_last0_test_tools)
    if(TARGET lastcot-run)
      add_dependencies(last0_export_test lastcot-run)
    endif()
  endfunction()
  cmake_language(DEFER DIRECTORY ${CMAKE_SOURCE_DIR} CALL _lastcot_last0_test_tools)
endif()
