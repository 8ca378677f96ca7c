# libnn is split in two so that the inference binary links no autograd or training code:
#   nn_core     tensors, context, forward kernels, weights I/O   (inference uses only this)
#   nn_autograd tape, differentiable ops, backward kernels, losses, optimisers
find_package(nlohmann_json 3 REQUIRED)

set(NN_CORE_SOURCES
  src/tensor.cpp
  src/context.cpp
  src/gemm.cpp
  src/sgemm_avx512.cpp
  src/sbgemm_avx512.cpp
  src/gemm_int8.cpp
  src/qgemm_x86.cpp
  src/silu_avx512.cpp
  src/kernels/elementwise.cpp
  src/kernels/reduce.cpp
  src/kernels/shape.cpp
  src/kernels/pool.cpp
  src/kernels/linear.cpp
  src/kernels/conv2d.cpp
  src/kernels/conv2d_int8.cpp
  src/kernels/deform_conv2d.cpp
  src/kernels/batch_norm.cpp
  src/io/atomic_file.cpp
  src/io/safetensors.cpp
)
add_library(nn_core STATIC ${NN_CORE_SOURCES})
target_include_directories(nn_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(nn_core PUBLIC Eigen3::Eigen PRIVATE nlohmann_json::nlohmann_json)
# Eigen stays single-threaded: libnn partitions work itself with the Context's thread count.
target_compile_definitions(nn_core PUBLIC EIGEN_DONT_PARALLELIZE)
if(AEROLITE_OPENMP)
  target_link_libraries(nn_core PUBLIC OpenMP::OpenMP_CXX)
endif()

if(NOT AEROLITE_INFERENCE_ONLY)
  set(NN_AUTOGRAD_SOURCES
    src/autograd.cpp
    src/kernels/elementwise_backward.cpp
    src/kernels/shape_backward.cpp
    src/kernels/conv2d_backward.cpp
    src/kernels/deform_conv2d_backward.cpp
    src/kernels/batch_norm_backward.cpp
    src/kernels/loss.cpp
    src/ops/ops_elementwise.cpp
    src/ops/ops_reduce.cpp
    src/ops/ops_shape.cpp
    src/ops/ops_nn.cpp
    src/ops/ops_loss.cpp
    src/ops/registry.cpp
    src/optim/optimizer.cpp
    src/optim/schedule.cpp
    src/optim/ema.cpp
  )
  add_library(nn_autograd STATIC ${NN_AUTOGRAD_SOURCES})
  # The optimisers' square roots (of sums of squares, never negative) need not set errno: without
  # this the compiler keeps the Adam update scalar (sqrtf's errno path cannot be vectorised).
  set_source_files_properties(src/optim/optimizer.cpp PROPERTIES COMPILE_OPTIONS "-fno-math-errno")
  target_link_libraries(nn_autograd PUBLIC nn_core)
endif()
