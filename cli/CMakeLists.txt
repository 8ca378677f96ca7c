# The command line of every tool (docs/ARCHITECTURE.md): CLI11 (Debian libcli11-dev, header only) and
# the shared setup in aerolite/cli.h. A hard requirement: no tool has a hand-rolled parser.
find_package(CLI11 2 CONFIG REQUIRED)

# The version --version prints: the project version and the source tree's commit (git describe), stamped
# at every build into one small file, so a new commit rebuilds that file alone and relinks the tools.
set(_version_cpp ${CMAKE_CURRENT_BINARY_DIR}/version.cpp)
add_custom_target(aerolite_version_stamp
  COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DOUT=${_version_cpp} -DVERSION=${PROJECT_VERSION}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/version.cmake
  BYPRODUCTS ${_version_cpp}
  COMMENT "" VERBATIM)
add_library(aerolite_version STATIC ${_version_cpp})
add_dependencies(aerolite_version aerolite_version_stamp)
target_include_directories(aerolite_version PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)

# Header only: CLI11 and aerolite/cli.h; links nothing but the version file (the embedded build stays lean).
add_library(aerolite_cli INTERFACE)
target_include_directories(aerolite_cli INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_cli INTERFACE CLI11::CLI11 aerolite_version)
