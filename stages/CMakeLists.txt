# Each subfolder with a CMakeLists.txt is one component (a format, a stage, ...).
# -DLASTCOT_COMPONENTS="rlds;ingest" configures only those (for working on one piece while
# another is half-written); empty = all.
file(GLOB _children LIST_DIRECTORIES true RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/*)
list(SORT _children)
foreach(_c ${_children})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${_c}/CMakeLists.txt)
    if(LASTCOT_COMPONENTS AND NOT _c IN_LIST LASTCOT_COMPONENTS)
      continue()
    endif()
    add_subdirectory(${_c})
  endif()
endforeach()
