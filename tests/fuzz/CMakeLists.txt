# libFuzzer harnesses of the file parsers (AEROLITE_FUZZ=ON with clang; scripts/fuzz.sh builds and runs them).
# Each harness calls one parser on the input bytes; the parser's documented exceptions are a normal outcome, anything
# else (a crash, a sanitizer report, another exception, a timeout) is a finding. docs/TESTING.md, "Fuzzing".
find_package(nlohmann_json 3 REQUIRED)

add_custom_target(aerolite_fuzzers)
function(aerolite_fuzzer name)
  cmake_parse_arguments(F "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${name}.cpp ${F_SOURCES})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_link_libraries(${name} PRIVATE ${F_LIBS})
  add_dependencies(aerolite_fuzzers ${name})
endfunction()

aerolite_fuzzer(fuzz_safetensors LIBS nn_core)
aerolite_fuzzer(fuzz_model_config LIBS aerolite_model)
# Only the hyperparameter parser, not the training library it lives in (which would pull in autograd).
aerolite_fuzzer(fuzz_train_config SOURCES ${PROJECT_SOURCE_DIR}/train/src/train_config.cpp
                LIBS aerolite_model nlohmann_json::nlohmann_json)
target_include_directories(fuzz_train_config PRIVATE ${PROJECT_SOURCE_DIR}/train/include)
aerolite_fuzzer(fuzz_coco LIBS aerolite_data)
aerolite_fuzzer(fuzz_landing_truth SOURCES ${PROJECT_SOURCE_DIR}/infer/warning/src/landing_truth.cpp
                LIBS nn_core nlohmann_json::nlohmann_json)
target_include_directories(fuzz_landing_truth PRIVATE ${PROJECT_SOURCE_DIR}/infer/warning/include)
aerolite_fuzzer(fuzz_alert_journal SOURCES ${PROJECT_SOURCE_DIR}/infer/alerts/src/journal.cpp
                LIBS nlohmann_json::nlohmann_json)
target_include_directories(fuzz_alert_journal PRIVATE ${PROJECT_SOURCE_DIR}/infer/alerts/src)
# The console's request handling (routes, token, the acknowledgement's body, the --serve address): no sockets.
aerolite_fuzzer(fuzz_console_request SOURCES ${PROJECT_SOURCE_DIR}/infer/console/src/console_request.cpp
                LIBS nlohmann_json::nlohmann_json)
target_include_directories(fuzz_console_request PRIVATE ${PROJECT_SOURCE_DIR}/infer/console/include)
