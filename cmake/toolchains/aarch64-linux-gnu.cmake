# Cross-compiling for 64-bit ARM Linux (Jetson-class boards) with Debian's cross toolchain:
#   apt-get install g++-aarch64-linux-gnu        (qemu-user to run the result on x86-64)
# Used by the "embedded-aarch64" preset (CMakePresets.json); docs/EMBEDDED.md.
#
# Libraries come only from the aarch64 sysroot (/usr/aarch64-linux-gnu: libc, libstdc++, libgomp).
# The header-only dependencies (Eigen, nlohmann-json, CLI11, stb) are architecture independent, so the
# build machine's copies under /usr/include and /usr/share are used as they are.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

set(AEROLITE_CROSS_TRIPLE aarch64-linux-gnu)
find_program(CMAKE_C_COMPILER ${AEROLITE_CROSS_TRIPLE}-gcc)
find_program(CMAKE_CXX_COMPILER ${AEROLITE_CROSS_TRIPLE}-g++)
if(NOT CMAKE_CXX_COMPILER)
  message(FATAL_ERROR "${AEROLITE_CROSS_TRIPLE}-g++ not found: apt-get install g++-aarch64-linux-gnu (scripts/build-embedded.sh aarch64 does it)")
endif()

set(CMAKE_FIND_ROOT_PATH /usr/${AEROLITE_CROSS_TRIPLE})
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)   # build tools run on the build machine
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)    # never link an x86-64 library
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)    # no x86-64 package configs (OpenCV, CURL, ...)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE BOTH)    # the cross g++ searches /usr/include too (header-only libs)

# Header-only package configs of the build machine (arch independent), found explicitly since
# package search is confined to the sysroot. Override with -D<Pkg>_DIR=... if they live elsewhere.
foreach(_pkg_dir IN ITEMS "Eigen3:/usr/share/eigen3/cmake" "nlohmann_json:/usr/share/cmake/nlohmann_json" "CLI11:/usr/share/cmake/CLI11")
  string(REPLACE ":" ";" _pd "${_pkg_dir}")
  list(GET _pd 0 _pkg)
  list(GET _pd 1 _dir)
  if(NOT DEFINED ${_pkg}_DIR AND EXISTS "${_dir}")
    set(${_pkg}_DIR "${_dir}" CACHE PATH "${_pkg} config (header only, from the build machine)")
  endif()
endforeach()

# qemu-user runs the aarch64 binaries on the build machine (try_run, tests).
find_program(AEROLITE_QEMU_AARCH64 qemu-aarch64)
if(AEROLITE_QEMU_AARCH64)
  set(CMAKE_CROSSCOMPILING_EMULATOR ${AEROLITE_QEMU_AARCH64})
endif()
