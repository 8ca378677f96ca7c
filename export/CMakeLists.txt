# The ONNX export (aerolite-export, docs/EMBEDDED.md): the model's primitive program as an ONNX graph.
# Optional: needs the ONNX library (Debian libonnx-dev) and protobuf (libprotobuf-dev); without them the
# tool is skipped and its tests report Skipped. Not linked into aerolite-infer (the lean binary).
find_package(nlohmann_json 3 REQUIRED)
find_package(ONNX QUIET CONFIG)
find_package(Protobuf QUIET)
if(ONNX_FOUND AND Protobuf_FOUND AND TARGET onnx)
  add_library(aerolite_export STATIC src/onnx_export.cpp)
  target_include_directories(aerolite_export PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(aerolite_export PUBLIC aerolite_model aerolite_runtime PRIVATE aerolite_cli onnx onnx_proto protobuf::libprotobuf
                                                                      nlohmann_json::nlohmann_json)
  add_executable(aerolite-export tools/aerolite_export.cpp)
  target_link_libraries(aerolite-export PRIVATE aerolite_export aerolite_cli)
else()
  message(STATUS "aerolite-export skipped: needs the ONNX library and protobuf (Debian libonnx-dev libprotobuf-dev)")
endif()
