# The configure summary: what this build tree has and what it lacks, so a missing optional
# component is seen at configure time, not discovered as a test that never ran.
function(aerolite_configure_summary)
  set(rows "")
  # row(WHAT WHY CONDITION...): CONDITION is any if() condition, e.g. TARGET aerolite_stream
  macro(row what why)
    if(${ARGN})
      string(APPEND rows "  ${what}: yes\n")
    else()
      string(APPEND rows "  ${what}: NO (${why})\n")
    endif()
  endmacro()
  find_program(AEROLITE_AARCH64_CXX aarch64-linux-gnu-g++)
  find_program(AEROLITE_QEMU_AARCH64 qemu-aarch64)
  row("OpenMP threads" "AEROLITE_OPENMP=OFF: single-threaded kernels" AEROLITE_OPENMP)
  row("-march=native" "portable build; -DAEROLITE_NATIVE=ON for training on this machine" AEROLITE_NATIVE)
  row("training, data, tests (not inference-only)" "AEROLITE_INFERENCE_ONLY=ON" NOT AEROLITE_INFERENCE_ONLY)
  row("OpenCV sources (video, camera, RTSP), drawing, aerolite-warn-eval"
      "OpenCV core/imgproc/imgcodecs/videoio not found" TARGET aerolite_stream)
  row("alert sinks (webhook, MQTT)" "libcurl or libmosquitto not found: Debian libcurl4-openssl-dev, libmosquitto-dev"
      TARGET aerolite_alerts)
  row("operator console (aerolite-infer --serve)" "cpp-httplib or OpenCV not found: Debian libcpp-httplib-dev"
      TARGET aerolite_console)
  row("ONNX export aerolite-export" "the ONNX library or protobuf not found: Debian libonnx-dev, libprotobuf-dev"
      TARGET aerolite-export)
  row("data-parallel training under mpirun (MPI)" "AEROLITE_MPI=OFF or MPI not found: Debian libopenmpi-dev, openmpi-bin"
      AEROLITE_HAVE_MPI)
  row("landing simulator aerolite-synth" "needs OpenCV videoio" TARGET aerolite_synth)
  row("embedded aarch64 test (cross compiler + qemu)"
      "Debian g++-aarch64-linux-gnu, qemu-user: the test reports Skipped" AEROLITE_AARCH64_CXX AND AEROLITE_QEMU_AARCH64)
  row("sanitizers (${AEROLITE_SANITIZE})" "AEROLITE_SANITIZE empty; the asan preset sets address,undefined"
      AEROLITE_SANITIZE)
  row("tests" "AEROLITE_BUILD_TESTS=OFF" AEROLITE_BUILD_TESTS)
  row("benchmarks (aerolite-bench, bench_ops)" "AEROLITE_BUILD_BENCHMARKS=OFF" AEROLITE_BUILD_BENCHMARKS)
  message(STATUS "AeroLite ${PROJECT_VERSION} configuration (${CMAKE_BUILD_TYPE}, ${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION}):\n${rows}")
endfunction()
