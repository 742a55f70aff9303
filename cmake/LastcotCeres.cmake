# lastcot_find_ceres(): find_package(Ceres 2.1) in the calling directory (imported targets are
# per directory) and drop ATLAS from its link interface. Sets Ceres_FOUND.
#
# Debian's Ceres config links its static libceres.a with ATLAS's libf77blas and libatlas. Linked
# into an executable with libtorch, ATLAS's sgemm_ would then serve libtorch's matrix products
# (the exe's own NEEDED entries come first in symbol lookup): slower than the OpenBLAS that
# libblas.so.3 selects (tools/setup.sh) and different in the last bits from Python's torch. Any
# BLAS serves Ceres, so the generic libblas / liblapack stay and ATLAS goes.
macro(lastcot_find_ceres)
  set(BLA_VENDOR Generic)  # the generic BLAS for the SuiteSparse targets Ceres' config makes
  find_package(Ceres 2.1 QUIET)
  if(Ceres_FOUND)
    get_target_property(_lc_ceres_libs Ceres::ceres INTERFACE_LINK_LIBRARIES)
    if(_lc_ceres_libs)
      list(FILTER _lc_ceres_libs EXCLUDE REGEX "libf77blas|libatlas")
      set_property(TARGET Ceres::ceres PROPERTY INTERFACE_LINK_LIBRARIES "${_lc_ceres_libs}")
    endif()
    foreach(_lc_t BLAS::BLAS LAPACK::LAPACK)
      if(TARGET ${_lc_t})
        get_target_property(_lc_l ${_lc_t} INTERFACE_LINK_LIBRARIES)
        if(_lc_l)
          list(FILTER _lc_l EXCLUDE REGEX "libf77blas|libatlas")
          set_property(TARGET ${_lc_t} PROPERTY INTERFACE_LINK_LIBRARIES "${_lc_l}")
        endif()
      endif()
    endforeach()
  endif()
endmacro()
