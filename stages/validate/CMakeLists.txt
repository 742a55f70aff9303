# lastcot-validate: data-quality checks, quarantine, a self-contained HTML report and stride /
# keyframe diagnostics over the canonical episodes (stages/validate/validate_stage.h).
find_package(Eigen3 REQUIRED NO_MODULE)

# The HTML report: report JSON -> one self-contained HTML file (inline SVG / PNG, no network).
add_library(lastcot_validate_report report_html.cc)
target_include_directories(lastcot_validate_report PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_validate_report PUBLIC lastcot_pipeline)
lastcot_test(report_html_test SOURCES report_html_test.cc LIBS lastcot_validate_report ${OpenCV_LIBS})

# Stride and keyframe diagnostics: PCA and distances between CoT targets (Eigen).
add_library(lastcot_validate_diagnostics diagnostics.cc)
target_include_directories(lastcot_validate_diagnostics PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_validate_diagnostics PUBLIC lastcot_pipeline Eigen3::Eigen)
lastcot_test(diagnostics_test SOURCES diagnostics_test.cc LIBS lastcot_validate_diagnostics)

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/validate_stage.cc)
  include(${CMAKE_CURRENT_SOURCE_DIR}/stage.cmake)
endif()
