# lastcot_rgbd: RGB-D folder readers: TUM RGB-D benchmark ("tum"), Open3D RGB-D folders
# ("open3d_rgbd") and PCL grabber frames ("pcl_grabber"). OpenCV decodes the 16-bit depth PNG/TIFF
# (and re-encodes PCL's TIFF colour as PNG); tinyxml2 (Debian libtinyxml2-dev) parses PCL's XML.
find_package(tinyxml2 CONFIG REQUIRED)
# Visible to the targets that link lastcot_rgbd from other folders (lastcot_formats).
if(NOT TARGET tinyxml2::tinyxml2)
  message(FATAL_ERROR "tinyxml2::tinyxml2 missing: install libtinyxml2-dev")
endif()
get_target_property(_tinyxml2_global tinyxml2::tinyxml2 IMPORTED_GLOBAL)
if(NOT _tinyxml2_global)
  set_target_properties(tinyxml2::tinyxml2 PROPERTIES IMPORTED_GLOBAL TRUE)
endif()

add_library(lastcot_rgbd rgbd_common.cc tum_reader.cc open3d_reader.cc pcl_grabber_reader.cc)
target_link_libraries(lastcot_rgbd PUBLIC lastcot_pipeline lastcot_image opencv_core PRIVATE tinyxml2::tinyxml2)
target_include_directories(lastcot_rgbd PUBLIC ${LASTCOT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})

lastcot_test(rgbd_reader_test SOURCES rgbd_reader_test.cc LIBS lastcot_rgbd)
