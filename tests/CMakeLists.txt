find_package(Catch2 2 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs)
include(Catch)

add_library(aerolite_catch_main OBJECT catch_main.cpp)
target_link_libraries(aerolite_catch_main PUBLIC Catch2::Catch2)

# One executable per area keeps rebuilds small; each test case is registered with CTest.
# OMP_WAIT_POLICY=passive, as the tools run (nn/omp_wait.h): ctest -j runs tests side by side, and
# spinning OpenMP threads of one test then starve the others (the 2-thread overfit test took over
# 600 s instead of about 60 when another process held a core). PROCESSORS N (optional): the test
# cases need N cores to themselves, ctest -j schedules them so.
function(aerolite_test name)
  cmake_parse_arguments(T "" "PROCESSORS" "" ${ARGN})
  add_executable(${name} ${T_UNPARSED_ARGUMENTS} $<TARGET_OBJECTS:aerolite_catch_main>)
  target_link_libraries(${name} PRIVATE nn_autograd Catch2::Catch2)
  target_compile_definitions(${name} PRIVATE AEROLITE_FIXTURE_DIR="${CMAKE_CURRENT_SOURCE_DIR}/reference/fixtures"
                                             AEROLITE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  if(NOT T_PROCESSORS)
    set(T_PROCESSORS 1)
  endif()
  catch_discover_tests(${name} TEST_PREFIX "${name}:"
                       PROPERTIES TIMEOUT 600 ENVIRONMENT "OMP_WAIT_POLICY=passive" PROCESSORS ${T_PROCESSORS})
endfunction()

# A test this build cannot make (an optional component was not found) is still registered: it
# prints the reason and CTest reports it as Skipped instead of it vanishing from the count.
function(aerolite_skipped_test name reason)
  add_test(NAME ${name} COMMAND bash -c "echo 'SKIPPED: ${name}: ${reason}'; exit 77")
  set_tests_properties(${name} PROPERTIES SKIP_RETURN_CODE 77)
endfunction()

aerolite_test(test_tensor test_tensor.cpp)
aerolite_test(test_bf16 test_bf16.cpp)
# the refusal on a CPU without AVX512_BF16, as the library sees it with this variable
add_test(NAME bf16_refused_without_cpu_feature COMMAND test_bf16 "[refusal]")
set_tests_properties(bf16_refused_without_cpu_feature PROPERTIES ENVIRONMENT "AEROLITE_CPU_NO_BF16=1")
aerolite_test(test_gradcheck test_gradcheck.cpp)
aerolite_test(test_torch_fixtures test_torch_fixtures.cpp)
aerolite_test(test_safetensors test_safetensors.cpp)
aerolite_test(test_optim test_optim.cpp)
aerolite_test(test_model test_model.cpp)
target_link_libraries(test_model PRIVATE aerolite_model_train aerolite_infer)
aerolite_test(test_blocks test_blocks.cpp)
aerolite_test(test_int8 test_int8.cpp)
target_link_libraries(test_int8 PRIVATE aerolite_infer)
# aerolite-quantize -> aerolite-infer / aerolite-bench on the int8 file, and the tools' errors (tests/check_int8_tools.sh)
if(TARGET aerolite-quantize AND TARGET aerolite-synth AND AEROLITE_BUILD_BENCHMARKS)
  add_test(NAME int8_tools COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_int8_tools.sh ${PROJECT_SOURCE_DIR}
                                   $<TARGET_FILE:aerolite-quantize> $<TARGET_FILE:aerolite-infer>
                                   $<TARGET_FILE:aerolite-bench> $<TARGET_FILE:aerolite-synth>)
  set_tests_properties(int8_tools PROPERTIES TIMEOUT 300)
endif()
# the held-out-family protocol at a tiny size (scripts/sim2real.sh, tests/check_sim2real.sh)
if(TARGET aerolite-synth AND TARGET aerolite-train AND TARGET aerolite-val)
  add_test(NAME sim2real_protocol COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_sim2real.sh ${PROJECT_SOURCE_DIR} ${CMAKE_BINARY_DIR})
  set_tests_properties(sim2real_protocol PROPERTIES TIMEOUT 300)
endif()
# scripts/compare_decisions.py (the int8 issue's equal-decisions figure) on hand-made warn-eval outputs
add_test(NAME compare_decisions_script COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_compare_decisions.sh ${PROJECT_SOURCE_DIR})
# the ablation script at a tiny size: 2 variants x 2 seeds, the table with spreads and the paper's rows
if(TARGET aerolite-train)
  add_test(NAME ablate_script COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_ablate.sh ${PROJECT_SOURCE_DIR} ${CMAKE_BINARY_DIR}
                                      $<TARGET_FILE:make_toy_dataset>)
  set_tests_properties(ablate_script PROPERTIES TIMEOUT 300)
endif()
target_link_libraries(test_blocks PRIVATE aerolite_model_train aerolite_infer)
target_compile_definitions(test_model PRIVATE AEROLITE_INFER_BIN="$<TARGET_FILE:aerolite-infer>")
add_dependencies(test_model aerolite-infer)

add_test(NAME infer_links_no_autograd COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_no_autograd.sh $<TARGET_FILE:aerolite-infer>)
aerolite_test(test_postprocess test_postprocess.cpp)
target_link_libraries(test_postprocess PRIVATE aerolite_infer)
aerolite_test(test_loss test_loss.cpp)
target_link_libraries(test_loss PRIVATE aerolite_train)
aerolite_test(test_metrics test_metrics.cpp)
target_link_libraries(test_metrics PRIVATE aerolite_train)
if(TARGET aerolite_trainer)
  aerolite_test(test_train test_train.cpp PROCESSORS 2)  # 2-thread training runs: the overfit test
  target_link_libraries(test_train PRIVATE aerolite_trainer)
  add_executable(make_toy_dataset make_toy_dataset.cpp)
  target_link_libraries(make_toy_dataset PRIVATE aerolite_cli nlohmann_json::nlohmann_json ${OpenCV_LIBS})
  target_include_directories(make_toy_dataset PRIVATE ${OpenCV_INCLUDE_DIRS})
  # --set precision=bf16 on a CPU without AVX512_BF16 (as the library sees it with this variable):
  # refused with exit 1 and the feature named, before any data is read
  add_test(NAME train_bf16_refused
           COMMAND bash -c "out=$(AEROLITE_CPU_NO_BF16=1 \"$1\" --data /nonexistent --cfg \"$2\" --set precision=bf16 2>&1); rc=$?; echo \"$out\"; [ $rc = 1 ] && grep -q AVX512_BF16 <<< \"$out\"" _ $<TARGET_FILE:aerolite-train> ${PROJECT_SOURCE_DIR}/models/aerolite-mdnet.json)
  add_test(NAME train_sigint_resume
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_sigint.sh $<TARGET_FILE:aerolite-train> $<TARGET_FILE:make_toy_dataset>)
  set_tests_properties(train_sigint_resume PROPERTIES TIMEOUT 600)
else()
  aerolite_skipped_test(test_train "the training loop (aerolite_trainer) needs OpenCV")
  aerolite_skipped_test(train_sigint_resume "the training loop (aerolite_trainer) needs OpenCV")
endif()
# Data-parallel training under mpirun, 2 ranks on the toy dataset (tests/mpi/check_mpi_train.sh MODE): the
# equivalence with one process (per-rank and synchronized BN), exact resume, a failing rank, a killed rank, a non-finite loss.
# ctest -L mpi selects them; Skipped where aerolite-train was built without MPI.
foreach(_mode IN ITEMS per-rank-bn sync-bn resume rank-fails rank-killed nan)
  if(TARGET aerolite_trainer AND AEROLITE_HAVE_MPI AND MPIEXEC_EXECUTABLE)
    add_test(NAME mpi_train_${_mode}
             COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/mpi/check_mpi_train.sh ${_mode} $<TARGET_FILE:aerolite-train>
                     $<TARGET_FILE:make_toy_dataset> ${MPIEXEC_EXECUTABLE})
    set_tests_properties(mpi_train_${_mode} PROPERTIES TIMEOUT 600 PROCESSORS 2)
    if(AEROLITE_SANITIZE)
      # OpenMPI 4.1 leaks its MCA components' allocations at MPI_Finalize and dlcloses them, so LeakSanitizer's
      # stacks end in "<unknown module>" and cannot be suppressed by name. Leak checking stays on for every
      # single-process test of the same trainer; ASan's memory errors and UBSan stay on here.
      set_tests_properties(mpi_train_${_mode} PROPERTIES ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0:abort_on_error=1")
    endif()
  else()
    aerolite_skipped_test(mpi_train_${_mode}
                          "aerolite-train without MPI (AEROLITE_MPI; Debian libopenmpi-dev, openmpi-bin) or without the training loop")
  endif()
  set_tests_properties(mpi_train_${_mode} PROPERTIES LABELS mpi)
endforeach()
# The same checks for the two ranks as two replicas (threads) of one process (--replicas 2, docs/TRAINING.md):
# no MPI needed. A replica cannot be killed alone, so rank-killed is MPI's only.
foreach(_mode IN ITEMS per-rank-bn sync-bn resume rank-fails nan)
  if(TARGET aerolite_trainer)
    add_test(NAME replicas_train_${_mode}
             COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/mpi/check_mpi_train.sh ${_mode} $<TARGET_FILE:aerolite-train>
                     $<TARGET_FILE:make_toy_dataset> replicas)
    set_tests_properties(replicas_train_${_mode} PROPERTIES TIMEOUT 600 PROCESSORS 2 LABELS replicas)
  else()
    aerolite_skipped_test(replicas_train_${_mode} "the training loop (aerolite_trainer) needs OpenCV")
  endif()
endforeach()
aerolite_test(test_deviation test_deviation.cpp)
target_link_libraries(test_deviation PRIVATE aerolite_infer)
aerolite_test(test_landing_memory test_landing_memory.cpp)
target_link_libraries(test_landing_memory PRIVATE aerolite_infer)
if(TARGET aerolite_synth)
  aerolite_test(test_warning_oracle test_warning_oracle.cpp)
  target_link_libraries(test_warning_oracle PRIVATE aerolite_infer aerolite_synth)
else()
  aerolite_skipped_test(test_warning_oracle "needs the simulator (aerolite_synth: OpenCV videoio)")
endif()
if(TARGET aerolite_stream)
  aerolite_test(test_infer_source test_infer_source.cpp)
  target_link_libraries(test_infer_source PRIVATE aerolite_stream nlohmann_json::nlohmann_json)
  target_compile_definitions(test_infer_source PRIVATE AEROLITE_INFER_BIN="$<TARGET_FILE:aerolite-infer>")
  add_dependencies(test_infer_source aerolite-infer)
  if(TARGET aerolite_alerts)  # aerolite-infer is then built with --webhook/--mqtt (infer/CMakeLists.txt)
    target_compile_definitions(test_infer_source PRIVATE AEROLITE_INFER_HAS_ALERTS)
  endif()
else()
  aerolite_skipped_test(test_infer_source "frame sources need OpenCV (core, imgproc, imgcodecs, videoio)")
endif()
if(TARGET aerolite_plot)
  aerolite_test(test_plot_axis test_plot_axis.cpp)
  target_link_libraries(test_plot_axis PRIVATE aerolite_plot)
else()
  aerolite_skipped_test(test_plot_axis "the plotting helper needs OpenCV")
endif()
if(TARGET aerolite_stream AND TARGET aerolite_data)
  aerolite_test(test_crop_resize test_crop_resize.cpp)
  target_link_libraries(test_crop_resize PRIVATE aerolite_data aerolite_stream)
else()
  aerolite_skipped_test(test_crop_resize "needs the data pipeline and the OpenCV frame pipeline")
endif()
if(TARGET aerolite_alerts)
  aerolite_test(test_alerts test_alerts.cpp)
  target_link_libraries(test_alerts PRIVATE aerolite_alerts nlohmann_json::nlohmann_json)
  add_executable(alerts_driver alerts/alerts_driver.cpp)
  target_link_libraries(alerts_driver PRIVATE aerolite_alerts aerolite_cli nlohmann_json::nlohmann_json)
  add_test(NAME alerts_integration
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/alerts/check_alerts_integration.sh $<TARGET_FILE:alerts_driver>)
  set_tests_properties(alerts_integration PROPERTIES TIMEOUT 120)
else()
  aerolite_skipped_test(test_alerts "the alert sinks need libcurl and libmosquitto (libcurl4-openssl-dev, libmosquitto-dev)")
  aerolite_skipped_test(alerts_integration "the alert sinks need libcurl and libmosquitto")
endif()
# The operator console (aerolite-infer --serve): the request checks, a real server against malformed requests, the
# token, and slow and stalled clients (test_console); the page in headless Chromium against aerolite-infer --serve on
# a simulated deviating landing over RTSP, the acknowledgement at the journal and at mosquitto
# (tests/console/check_console_browser.sh; Skipped without chromium).
if(TARGET aerolite_console)
  aerolite_test(test_console test_console.cpp)
  target_link_libraries(test_console PRIVATE aerolite_console aerolite_console_request nlohmann_json::nlohmann_json)
else()
  aerolite_skipped_test(test_console "the console needs cpp-httplib (libcpp-httplib-dev) and OpenCV")
endif()
if(TARGET aerolite_console AND TARGET aerolite_alerts AND TARGET aerolite-synth)
  add_test(NAME console_browser
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/console/check_console_browser.sh $<TARGET_FILE:aerolite-infer>
                   $<TARGET_FILE:aerolite-synth> $<TARGET_FILE:aerolite-info> ${PROJECT_SOURCE_DIR}
                   ${CMAKE_CURRENT_BINARY_DIR}/console_browser)
  set_tests_properties(console_browser PROPERTIES TIMEOUT 240 SKIP_RETURN_CODE 77)
else()
  aerolite_skipped_test(console_browser "needs the console, the alert sinks and the simulator")
endif()
# The warning system on a real RTSP stream (GStreamer RTSP server) with a stall, a reconnect, a clean SIGINT stop
# and the alert at a real webhook receiver and a real mosquitto broker (tests/stream/check_stream_alerts.sh).
if(TARGET aerolite_alerts AND TARGET aerolite_stream AND TARGET aerolite-synth)
  add_test(NAME stream_rtsp_alerts
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/stream/check_stream_alerts.sh $<TARGET_FILE:aerolite-infer>
                   $<TARGET_FILE:aerolite-synth> $<TARGET_FILE:aerolite-info> ${PROJECT_SOURCE_DIR})
  set_tests_properties(stream_rtsp_alerts PROPERTIES TIMEOUT 180)
else()
  aerolite_skipped_test(stream_rtsp_alerts "needs the alert sinks, the OpenCV sources and the simulator")
endif()
# The ONNX export (tests/check_onnx_export.sh): aerolite-export against aerolite-infer in ONNX Runtime (node +
# onnxruntime-node, installed when missing), and its errors. ctest -L onnx selects them.
if(TARGET aerolite-export)
  add_executable(onnx_parity_case onnx_parity_case.cpp)  # random weights whose outputs depend on the input
  target_link_libraries(onnx_parity_case PRIVATE aerolite_model_train aerolite_cli)
  add_test(NAME onnx_export_parity
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_onnx_export.sh parity $<TARGET_FILE:aerolite-export>
                   $<TARGET_FILE:aerolite-infer> $<TARGET_FILE:aerolite-info> $<TARGET_FILE:onnx_parity_case>
                   ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/onnx_export)
  set_tests_properties(onnx_export_parity PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)
  add_test(NAME onnx_export_errors
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_onnx_export.sh errors $<TARGET_FILE:aerolite-export>
                   $<TARGET_FILE:aerolite-info> ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/onnx_export)
else()
  aerolite_skipped_test(onnx_export_parity "aerolite-export needs the ONNX library and protobuf (libonnx-dev, libprotobuf-dev)")
  aerolite_skipped_test(onnx_export_errors "aerolite-export needs the ONNX library and protobuf (libonnx-dev, libprotobuf-dev)")
endif()
# aerolite-export --int8 (QDQ) of aerolite-quantize's file: ONNX Runtime against aerolite's int8 path, and the errors
if(TARGET aerolite-export AND TARGET aerolite-quantize)
  add_test(NAME onnx_export_int8
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_onnx_export.sh int8 $<TARGET_FILE:aerolite-export>
                   $<TARGET_FILE:aerolite-infer> $<TARGET_FILE:aerolite-quantize> ${PROJECT_SOURCE_DIR}
                   ${CMAKE_CURRENT_BINARY_DIR}/onnx_export)
  set_tests_properties(onnx_export_int8 PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)
  add_test(NAME onnx_export_int8_errors
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_onnx_export.sh int8-errors $<TARGET_FILE:aerolite-export>
                   $<TARGET_FILE:aerolite-quantize> ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/onnx_export)
  set_tests_properties(onnx_export_int8_errors PROPERTIES TIMEOUT 120)
else()
  aerolite_skipped_test(onnx_export_int8 "needs aerolite-export (libonnx-dev, libprotobuf-dev) and aerolite-quantize (OpenCV)")
  aerolite_skipped_test(onnx_export_int8_errors "needs aerolite-export (libonnx-dev, libprotobuf-dev) and aerolite-quantize (OpenCV)")
endif()
set_tests_properties(onnx_export_parity onnx_export_errors onnx_export_int8 onnx_export_int8_errors PROPERTIES LABELS onnx)
add_subdirectory(embedded)

# The shared command line (cli/, CLI11) of every tool: --help, --version, an unknown option, a missing value
# and, for the tools with many options, the --options file (tests/check_cli.sh TOOL [SUBCOMMAND] OPTION
# [--options-file]). A tool this build does not make is left out; the benchmarks are added after tests/.
foreach(_check IN ITEMS
    "aerolite-info|--imgsz" "aerolite-train|--epochs|--options-file" "aerolite-val|--imgsz" "aerolite-select|--pool"
    "aerolite-data|show|--coco" "aerolite-synth|still|--width|--options-file" "aerolite-synth|bench|--frames"
    "bench_synth|--frames" "bench_loader|--workers" "aerolite-infer|--threads|--options-file" "aerolite-export|--imgsz"
    "aerolite-warn-eval|--landings" "aerolite-quantize|--calib" "aerolite-bench|--imgsz" "bench_ops|--threads" "make_toy_dataset|-"
    "alerts_driver|--count")
  string(REPLACE "|" ";" _args "${_check}")
  list(POP_FRONT _args _tool)
  if(NOT TARGET ${_tool} AND NOT (AEROLITE_BUILD_BENCHMARKS AND _tool MATCHES "^(aerolite-bench|bench_ops)$"))
    continue()
  endif()
  set(_name cli_${_tool})
  list(GET _args 0 _sub)
  if(NOT _sub MATCHES "^-")
    set(_name ${_name}_${_sub})
  endif()
  add_test(NAME ${_name} COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_cli.sh $<TARGET_FILE:${_tool}> ${_args})
endforeach()

# The parsers' libFuzzer harnesses (tests/fuzz), a short run: scripts/fuzz.sh builds them with clang + ASan + UBSan in
# BUILD/fuzz (its own tree) and fuzzes each for 15 s after replaying tests/fuzz/regressions. Skipped (77) when clang
# or libFuzzer is missing. It takes both cores (the build), so ctest -j runs it alone. The long run: docs/TESTING.md.
add_test(NAME fuzz_short COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/fuzz.sh --seconds 15)
set_tests_properties(fuzz_short PROPERTIES LABELS fuzz SKIP_RETURN_CODE 77 TIMEOUT 1800 PROCESSORS 2
                     ENVIRONMENT "BUILD_DIR=${CMAKE_BINARY_DIR}/fuzz;JOBS=2")
