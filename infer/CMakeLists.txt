# The inference side, one folder per concern (docs/ARCHITECTURE.md):
#   runtime/  the inference executor and the YOLOv5 post-processing        -> aerolite_runtime
#   warning/  the per-frame pipeline (frame_core), the decision rules, the warning metrics
#             (and their plots, OpenCV)                                     -> aerolite_infer (plots: aerolite_stream)
#   stream/   what a --source names, and frames from images, videos, cameras, streams (OpenCV)
#                                                                           -> aerolite_infer / aerolite_stream
#   alerts/   alert delivery: the dispatcher, its journal, webhook and MQTT -> aerolite_alerts
#   console/  the operator console of aerolite-infer --serve (cpp-httplib)  -> aerolite_console (request checks:
#             aerolite_console_request)
#   plot/     nice axis ticks and the atomic PNG write                      -> aerolite_plot
# A folder includes only the folders its target links: runtime nothing of the others, warning the
# runtime, stream the warning system. The lean inference runtime (the embedded binary) is
# aerolite_runtime + aerolite_infer: nn_core kernels and the model definition, no autograd, no OpenCV.
find_package(nlohmann_json 3 REQUIRED)
add_library(aerolite_runtime STATIC runtime/src/infer_model.cpp runtime/src/postprocess.cpp runtime/src/quant.cpp
                                    runtime/src/calibrate.cpp)
target_include_directories(aerolite_runtime PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/runtime/include)
target_link_libraries(aerolite_runtime PUBLIC aerolite_model nn_core)

# frame_core: the per-frame warning pipeline on plain RGB buffers (no OpenCV; docs/EMBEDDED.md). No FMA
# contraction there, so its resize gives the same pixels on x86-64 and aarch64 (and as OpenCV).
# Decision code is standard-library only; nlohmann-json is used privately by the JSON writer.
add_library(aerolite_infer STATIC warning/src/frame_core.cpp warning/src/deviation.cpp warning/src/landing_memory.cpp
                                  warning/src/warning_metrics.cpp warning/src/landing_truth.cpp stream/src/source_kind.cpp)
set_source_files_properties(warning/src/frame_core.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
target_include_directories(aerolite_infer PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/warning/include
                                                 ${CMAKE_CURRENT_SOURCE_DIR}/stream/include)
target_link_libraries(aerolite_infer PUBLIC aerolite_runtime PRIVATE nlohmann_json::nlohmann_json)

add_executable(aerolite-infer tools/aerolite_infer.cpp)
target_link_libraries(aerolite-infer PRIVATE aerolite_infer aerolite_cli nlohmann_json::nlohmann_json)
# Without OpenCV, --source reads images with stb_image (header only, Debian libstb-dev; the
# implementation is compiled into aerolite_infer.cpp). Unused by the OpenCV build.
find_path(AEROLITE_STB_INCLUDE_DIR stb_image.h PATH_SUFFIXES stb)
if(AEROLITE_STB_INCLUDE_DIR)
  target_include_directories(aerolite-infer PRIVATE ${AEROLITE_STB_INCLUDE_DIR})
  target_compile_definitions(aerolite-infer PRIVATE AEROLITE_WITH_STB)
else()
  message(STATUS "stb_image.h not found (libstb-dev): without OpenCV, aerolite-infer has the tensor mode only")
endif()

# The plotting helper shared by the training plots and the warning plots: nice axis ticks and the
# atomic PNG write (OpenCV imgcodecs).
find_package(OpenCV QUIET COMPONENTS core imgcodecs)
if(OpenCV_FOUND)
  add_library(aerolite_plot STATIC plot/src/plot_axis.cpp)
  target_include_directories(aerolite_plot PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/plot/include ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(aerolite_plot PUBLIC nn_core ${OpenCV_LIBS})
endif()

# Frames from images, videos, cameras and streams, and the per-frame warning pipeline (OpenCV).
# Without OpenCV (the embedded build) aerolite-infer takes images and folders only (stb_image, above).
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs videoio)
if(OpenCV_FOUND)
  add_library(aerolite_stream STATIC stream/src/frame_pipeline.cpp stream/src/frame_source.cpp warning/src/warning_plots.cpp)
  target_include_directories(aerolite_stream PUBLIC ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(aerolite_stream PUBLIC aerolite_infer ${OpenCV_LIBS} PRIVATE aerolite_plot nlohmann_json::nlohmann_json)
  target_link_libraries(aerolite-infer PRIVATE aerolite_stream)
  target_compile_definitions(aerolite-infer PRIVATE AEROLITE_WITH_OPENCV)
  find_package(Threads REQUIRED)
  target_link_libraries(aerolite_stream PUBLIC Threads::Threads)
  add_executable(aerolite-warn-eval tools/aerolite_warn_eval.cpp)
  target_link_libraries(aerolite-warn-eval PRIVATE aerolite_stream aerolite_cli nlohmann_json::nlohmann_json)
  # Post-training int8 quantization: calibration images (a folder or a COCO dataset) -> W.int8.safetensors
  add_executable(aerolite-quantize tools/aerolite_quantize.cpp)
  target_link_libraries(aerolite-quantize PRIVATE aerolite_stream aerolite_cli nlohmann_json::nlohmann_json)
endif()

# Alert delivery: webhook (libcurl) and MQTT (libmosquitto) sinks behind a non-blocking dispatcher (docs/ALERTS.md).
# Needs only nn_core (the atomic journal rewrite, nn/atomic_file.h); skipped when either client library is missing.
find_package(CURL QUIET)
find_package(PkgConfig QUIET)
if(PKG_CONFIG_FOUND)
  pkg_check_modules(MOSQUITTO QUIET IMPORTED_TARGET libmosquitto)
endif()
find_package(Threads REQUIRED)
if(CURL_FOUND AND MOSQUITTO_FOUND)
  add_library(aerolite_alerts STATIC alerts/src/alerts.cpp alerts/src/alert_sinks.cpp alerts/src/journal.cpp)
  target_include_directories(aerolite_alerts PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/alerts/include)
  target_link_libraries(aerolite_alerts PRIVATE nn_core CURL::libcurl PkgConfig::MOSQUITTO nlohmann_json::nlohmann_json
                                                Threads::Threads)
else()
  message(STATUS "aerolite_alerts skipped: needs libcurl (${CURL_FOUND}) and libmosquitto (${MOSQUITTO_FOUND})")
endif()
# aerolite-infer --webhook/--mqtt: the OpenCV (streaming) build with the alert sinks.
if(TARGET aerolite_alerts AND TARGET aerolite_stream)
  target_link_libraries(aerolite-infer PRIVATE aerolite_alerts)
  target_compile_definitions(aerolite-infer PRIVATE AEROLITE_WITH_ALERTS)
endif()

# The operator console (aerolite-infer --serve; docs/WARNING.md): an HTTP server (cpp-httplib, Debian
# libcpp-httplib-dev) with the page of infer/console/web/ embedded in the binary. Its own library, built only when
# httplib and the OpenCV frame pipeline are there; the embedded build (no OpenCV) never has it. The request checks
# (console_request.cpp: address, token, routes, the acknowledgement's body) need neither: the fuzzer compiles them alone.
if(PKG_CONFIG_FOUND)
  pkg_check_modules(HTTPLIB QUIET IMPORTED_TARGET cpp-httplib)
endif()
if(HTTPLIB_FOUND AND TARGET aerolite_stream)
  add_library(aerolite_console_request STATIC console/src/console_request.cpp)
  target_include_directories(aerolite_console_request PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/console/include)
  target_link_libraries(aerolite_console_request PRIVATE nlohmann_json::nlohmann_json)
  set(_web ${CMAKE_CURRENT_SOURCE_DIR}/console/web)
  set(_web_files ${_web}/index.html ${_web}/console.js ${_web}/console.css)
  set(_assets ${CMAKE_CURRENT_BINARY_DIR}/console_assets.cpp)
  string(REPLACE ";" "|" _web_list "${_web_files}")  # one argument through the shell
  add_custom_command(OUTPUT ${_assets}
                     COMMAND ${CMAKE_COMMAND} -DOUT=${_assets} -DNAMESPACE=aerolite::console "-DFILES=${_web_list}"
                             -P ${PROJECT_SOURCE_DIR}/cmake/embed_files.cmake
                     DEPENDS ${_web_files} ${PROJECT_SOURCE_DIR}/cmake/embed_files.cmake
                     COMMENT "Embedding the console page (infer/console/web)" VERBATIM)
  add_library(aerolite_console STATIC console/src/console.cpp ${_assets})
  target_include_directories(aerolite_console PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/console/include
                                              PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/console/src)
  target_link_libraries(aerolite_console PUBLIC aerolite_stream PRIVATE aerolite_console_request PkgConfig::HTTPLIB
                                                nlohmann_json::nlohmann_json Threads::Threads)
  target_link_libraries(aerolite-infer PRIVATE aerolite_console)
  target_compile_definitions(aerolite-infer PRIVATE AEROLITE_WITH_CONSOLE)
else()
  message(STATUS "aerolite_console (aerolite-infer --serve) skipped: needs cpp-httplib (libcpp-httplib-dev: ${HTTPLIB_FOUND}) and OpenCV")
endif()
