# The geometry stage: depth predictions (VGGT-style) -> depth, confidence and cameras on each
# camera's source pixel grid, in one frame and one scale per episode (docs/pointclouds.md).
#   lastcot_geometry: options, VGGT's preprocessing map, Sim(3) alignment (Ceres), the per-camera
#                     import; no workspace I/O.
#   lastcot_geometry_stage: the stage, used by tools/lastcot-geometry.
# Ceres without ATLAS (cmake/LastcotCeres.cmake says why).
lastcot_find_ceres()
if(NOT Ceres_FOUND)
  message(WARNING "geometry: Ceres not found (apt-get install libceres-dev); stage not built")
  return()
endif()
if(NOT TARGET lastcot_predictions)
  message(WARNING "geometry: formats/predictions not configured; stage not built")
  return()
endif()
add_library(lastcot_geometry options.cc preprocess.cc align.cc predict.cc)
target_include_directories(lastcot_geometry PUBLIC ${LASTCOT_SOURCE_DIR})
target_link_libraries(lastcot_geometry
  PUBLIC lastcot_pipeline lastcot_predictions
  PUBLIC lastcot_pil_resize
  PRIVATE lastcot_image Ceres::ceres)

add_library(lastcot_geometry_stage geometry_stage.cc)
target_link_libraries(lastcot_geometry_stage PUBLIC lastcot_pipeline PRIVATE lastcot_geometry)
# geometry.source: model needs libtorch (pipeline/torch_module.h); without it the stage builds
# with the import source only and says so. lastcot_geometry_stage links no libtorch.
if(TARGET lastcot_torch)
  find_package(Torch REQUIRED)  # its imported targets are visible per directory
  add_library(lastcot_geometry_model model.cc)
  target_link_libraries(lastcot_geometry_model
    PUBLIC lastcot_geometry lastcot_torch
    PRIVATE lastcot_pil_resize lastcot_image)
  # The same stage with the model source, for tools/lastcot-geometry-torch (geometry_stage.h).
  add_library(lastcot_geometry_stage_torch geometry_stage.cc)
  target_link_libraries(lastcot_geometry_stage_torch PUBLIC lastcot_pipeline
                        PRIVATE lastcot_geometry lastcot_geometry_model)
  target_compile_definitions(lastcot_geometry_stage_torch PRIVATE LASTCOT_GEOMETRY_MODEL)
  lastcot_test(geometry_model_test SOURCES model_test.cc LIBS lastcot_geometry_model)
endif()

lastcot_test(geometry_test SOURCES geometry_test.cc
             LIBS lastcot_geometry lastcot_webdataset Ceres::ceres)
