# Data input: COCO reader, input pipeline (center crop, augmentations), batch loader, aerolite-data tool.
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

add_library(aerolite_data STATIC
  src/mask.cpp
  src/image_io.cpp
  src/coco.cpp
  src/pipeline.cpp
  src/loader.cpp
)
target_include_directories(aerolite_data PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(aerolite_data SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(aerolite_data PUBLIC nn_core ${OpenCV_LIBS} Threads::Threads PRIVATE nlohmann_json::nlohmann_json)

add_executable(aerolite-data tools/aerolite_data.cpp)
target_link_libraries(aerolite-data PRIVATE aerolite_data aerolite_cli)

# Loader throughput benchmark (synthetic COCO data made on the fly). With the training executor
# available it also times one training step of the model, for the loader/training ratio.
add_executable(bench_loader bench/bench_loader.cpp)
target_link_libraries(bench_loader PRIVATE aerolite_data aerolite_cli nlohmann_json::nlohmann_json)
if(TARGET aerolite_model_train)
  target_link_libraries(bench_loader PRIVATE aerolite_model_train)
  target_compile_definitions(bench_loader PRIVATE AEROLITE_BENCH_TRAIN=1
                             AEROLITE_MODEL_CONFIG="${PROJECT_SOURCE_DIR}/models/aerolite-mdnet.json")
endif()

if(AEROLITE_BUILD_TESTS)
  find_package(Catch2 2 REQUIRED)
  include(Catch)
  enable_testing()
  add_executable(test_data tests/test_data.cpp ${PROJECT_SOURCE_DIR}/tests/catch_main.cpp)
  target_link_libraries(test_data PRIVATE aerolite_data nlohmann_json::nlohmann_json Catch2::Catch2)
  target_compile_definitions(test_data PRIVATE AEROLITE_DATA_TOOL="$<TARGET_FILE:aerolite-data>")
  add_dependencies(test_data aerolite-data)
  catch_discover_tests(test_data TEST_PREFIX "test_data:" PROPERTIES TIMEOUT 300)
endif()

# The landing simulator lives in synth/ (its own CMakeLists).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/synth/CMakeLists.txt)
  add_subdirectory(synth)
endif()
