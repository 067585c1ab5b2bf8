# find_package(lightglue): the C ABI of lightglue-wgpu, installed by capi/install.sh.
#   lightglue::lightglue         the shared library (liblightglue.so / .dylib) and its headers
#   lightglue::lightglue_static  the static library (liblightglue.a) and what it links with
# The headers: lightglue.h (C) and lightglue.hpp (C++17).
include(CMakeFindDependencyMacro)
find_dependency(Threads)

get_filename_component(_lightglue_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)
if(APPLE)
  set(_lightglue_shared "${_lightglue_prefix}/lib/liblightglue.dylib")
else()
  set(_lightglue_shared "${_lightglue_prefix}/lib/liblightglue.so")
endif()

if(NOT TARGET lightglue::lightglue)
  add_library(lightglue::lightglue SHARED IMPORTED)
  set_target_properties(lightglue::lightglue PROPERTIES
    IMPORTED_LOCATION "${_lightglue_shared}"
    INTERFACE_INCLUDE_DIRECTORIES "${_lightglue_prefix}/include")
endif()

if(NOT TARGET lightglue::lightglue_static)
  add_library(lightglue::lightglue_static STATIC IMPORTED)
  set(_lightglue_native Threads::Threads ${CMAKE_DL_LIBS})
  if(UNIX AND NOT APPLE)
    list(APPEND _lightglue_native m rt util)
  endif()
  set_target_properties(lightglue::lightglue_static PROPERTIES
    IMPORTED_LOCATION "${_lightglue_prefix}/lib/liblightglue.a"
    INTERFACE_INCLUDE_DIRECTORIES "${_lightglue_prefix}/include"
    INTERFACE_LINK_LIBRARIES "${_lightglue_native}")
endif()

set(lightglue_FOUND TRUE)
unset(_lightglue_prefix)
unset(_lightglue_shared)
unset(_lightglue_native)
