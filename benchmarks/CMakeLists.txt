find_package(nlohmann_json 3 REQUIRED)
add_executable(bench_ops bench_ops.cpp)
target_link_libraries(bench_ops PRIVATE nn_autograd aerolite_cli nlohmann_json::nlohmann_json)
target_compile_definitions(bench_ops PRIVATE AEROLITE_BENCH_DIR="${CMAKE_CURRENT_SOURCE_DIR}")

# Whole-model benchmark (inference and training step), one JSON line per run.
add_executable(aerolite-bench aerolite_bench.cpp fma_peak.cpp)
target_link_libraries(aerolite-bench PRIVATE aerolite_train aerolite_infer aerolite_cli)
target_compile_definitions(aerolite-bench PRIVATE AEROLITE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
