# The lean inference runtime: nn_core kernels + the model definition. No autograd, no training code.
find_package(nlohmann_json 3 REQUIRED)
add_library(aerolite_infer STATIC src/infer_model.cpp src/postprocess.cpp)
target_include_directories(aerolite_infer PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_infer PUBLIC aerolite_model nn_core)

add_executable(aerolite-infer tools/aerolite_infer.cpp)
target_link_libraries(aerolite-infer PRIVATE aerolite_infer)

# Frames from images, videos, cameras and streams, and the per-frame warning pipeline (OpenCV).
# Without OpenCV (the embedded build) aerolite-infer keeps the tensor mode only.
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs videoio)
if(OpenCV_FOUND)
  add_library(aerolite_stream STATIC src/frame_pipeline.cpp)
  target_include_directories(aerolite_stream PUBLIC ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(aerolite_stream PUBLIC aerolite_infer ${OpenCV_LIBS} PRIVATE nlohmann_json::nlohmann_json)
  target_link_libraries(aerolite-infer PRIVATE aerolite_stream)
  target_compile_definitions(aerolite-infer PRIVATE AEROLITE_WITH_OPENCV)
endif()

# Landing deviation decision, alert confirmation and warning metrics (SPEC section 4; docs/WARNING.md).
# Decision code is standard-library only; nlohmann-json is used privately by the JSON writer.
find_package(nlohmann_json 3 REQUIRED)
target_sources(aerolite_infer PRIVATE src/deviation.cpp src/warning_metrics.cpp)
target_link_libraries(aerolite_infer PRIVATE nlohmann_json::nlohmann_json)
