# aerolite-synth: the landing simulator (issue 4). Library, CLI, benchmark and tests.
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs videoio)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

add_library(aerolite_synth
  src/camera.cpp
  src/cli.cpp
  src/conditions.cpp
  src/geometry.cpp
  src/labels.cpp
  src/landing.cpp
  src/qr.cpp
  src/render.cpp
  src/faces.cpp
  src/layout.cpp
  src/look.cpp
  src/models.cpp
  src/nest.cpp
  src/preview.cpp
  src/still.cpp
  src/textures.cpp
  src/util.cpp
)
target_include_directories(aerolite_synth PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include ${OpenCV_INCLUDE_DIRS})
target_link_libraries(aerolite_synth PUBLIC nn_core ${OpenCV_LIBS} nlohmann_json::nlohmann_json Threads::Threads PRIVATE aerolite_cli)

add_executable(aerolite-synth tools/aerolite_synth.cpp)
target_link_libraries(aerolite-synth PRIVATE aerolite_synth)

add_executable(bench_synth tools/bench_synth.cpp)
target_link_libraries(bench_synth PRIVATE aerolite_synth)

if(AEROLITE_BUILD_TESTS)
  find_package(Catch2 2 REQUIRED)
  include(Catch)
  enable_testing()
  add_executable(test_synth tests/test_synth.cpp ${PROJECT_SOURCE_DIR}/tests/catch_main.cpp)
  target_link_libraries(test_synth PRIVATE aerolite_synth Catch2::Catch2)
  # Round trip through the COCO reader when the data library is part of the build.
  if(TARGET aerolite_data)
    target_link_libraries(test_synth PRIVATE aerolite_data)
    target_compile_definitions(test_synth PRIVATE AEROLITE_SYNTH_HAVE_COCO=1)
  endif()
  catch_discover_tests(test_synth TEST_PREFIX "test_synth:" PROPERTIES TIMEOUT 300)
endif()
