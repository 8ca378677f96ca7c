# The embedded build (docs/EMBEDDED.md): the static native and aarch64 aerolite-infer, built with the
# CMake presets in their own build trees under this directory, must give the same detections, with
# the aarch64 binary run under qemu-aarch64. Select with `ctest -L embedded`, skip with `-LE embedded`.
# Trained weights: AEROLITE_TEST_WEIGHTS=W.safetensors in the environment of ctest.
set(_aerolite_opencv_infer "")
if(TARGET aerolite_stream)
  set(_aerolite_opencv_infer $<TARGET_FILE:aerolite-infer>)  # the OpenCV build: its JSON must be the same
endif()
set(_aerolite_quantize "")
if(TARGET aerolite-quantize)
  set(_aerolite_quantize $<TARGET_FILE:aerolite-quantize>)  # the int8 file of the same weights on both
endif()
add_test(NAME embedded_aarch64
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_aarch64.sh ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/work
                 $<TARGET_FILE:aerolite-info> "${_aerolite_opencv_infer}" "${_aerolite_quantize}")
# It builds two trees itself (PROCESSORS: ctest -j keeps the cores for it); 77 = tools missing, skipped.
set_tests_properties(embedded_aarch64 PROPERTIES LABELS embedded TIMEOUT 1800 SKIP_RETURN_CODE 77 PROCESSORS 2)
