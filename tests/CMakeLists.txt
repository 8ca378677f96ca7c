find_package(Catch2 2 REQUIRED)
include(Catch)

add_library(aerolite_catch_main OBJECT catch_main.cpp)
target_link_libraries(aerolite_catch_main PUBLIC Catch2::Catch2)

# One executable per area keeps rebuilds small; each test case is registered with CTest.
function(aerolite_test name)
  add_executable(${name} ${ARGN} $<TARGET_OBJECTS:aerolite_catch_main>)
  target_link_libraries(${name} PRIVATE nn_autograd Catch2::Catch2)
  target_compile_definitions(${name} PRIVATE AEROLITE_FIXTURE_DIR="${CMAKE_CURRENT_SOURCE_DIR}/reference/fixtures"
                                             AEROLITE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  catch_discover_tests(${name} TEST_PREFIX "${name}:" PROPERTIES TIMEOUT 600)
endfunction()

aerolite_test(test_tensor test_tensor.cpp)
aerolite_test(test_gradcheck test_gradcheck.cpp)
aerolite_test(test_torch_fixtures test_torch_fixtures.cpp)
aerolite_test(test_safetensors test_safetensors.cpp)
aerolite_test(test_optim test_optim.cpp)
aerolite_test(test_model test_model.cpp)
target_link_libraries(test_model PRIVATE aerolite_model_train aerolite_infer)
target_compile_definitions(test_model PRIVATE AEROLITE_INFER_BIN="$<TARGET_FILE:aerolite-infer>")
add_dependencies(test_model aerolite-infer)

add_test(NAME infer_links_no_autograd COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_no_autograd.sh $<TARGET_FILE:aerolite-infer>)
aerolite_test(test_postprocess test_postprocess.cpp)
target_link_libraries(test_postprocess PRIVATE aerolite_infer)
aerolite_test(test_loss test_loss.cpp)
target_link_libraries(test_loss PRIVATE aerolite_train)
aerolite_test(test_metrics test_metrics.cpp)
target_link_libraries(test_metrics PRIVATE aerolite_train)
