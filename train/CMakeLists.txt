# Training framework: losses, metrics, validation, the training loop and its CLIs. Links autograd.
find_package(nlohmann_json 3 REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)

# comm / distributed: the data-parallel pieces without MPI (the benchmark's replicated step uses them too)
add_library(aerolite_train STATIC src/loss.cpp src/metrics.cpp src/train_config.cpp src/comm.cpp src/comm_threads.cpp
                                 src/distributed.cpp)
target_include_directories(aerolite_train PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_train PUBLIC aerolite_model_train PRIVATE nlohmann_json::nlohmann_json)

# The loop needs the data pipeline (data/) and the inference executor (validation of the EMA model).
if(TARGET aerolite_data)
  add_library(aerolite_trainer STATIC src/validator.cpp src/plots.cpp src/trainer.cpp)
  target_link_libraries(aerolite_trainer PUBLIC aerolite_train aerolite_data aerolite_infer aerolite_plot ${OpenCV_LIBS}
                                         PRIVATE nlohmann_json::nlohmann_json)
  # Data-parallel training (docs/TRAINING.md "Training on several machines"): the MPI Comm when MPI is
  # found (Debian: libopenmpi-dev), else a world of one process and no MPI symbols in the binaries.
  # Only MPI's C API is used (the project is C++ only: FindMPI's CXX component, without the C++ bindings).
  if(NOT AEROLITE_MPI STREQUAL "OFF")
    set(MPI_CXX_SKIP_MPICXX ON)
    if(AEROLITE_MPI STREQUAL "ON")
      find_package(MPI REQUIRED COMPONENTS CXX)
    else()
      find_package(MPI QUIET COMPONENTS CXX)
    endif()
  endif()
  if(MPI_CXX_FOUND AND NOT AEROLITE_MPI STREQUAL "OFF")
    target_sources(aerolite_trainer PRIVATE src/comm_mpi.cpp)
    target_link_libraries(aerolite_trainer PRIVATE MPI::MPI_CXX)  # only comm_mpi.cpp includes mpi.h
    set(AEROLITE_HAVE_MPI ON CACHE INTERNAL "aerolite-train runs data-parallel under mpirun")
  else()
    target_sources(aerolite_trainer PRIVATE src/comm_single_world.cpp)
    set(AEROLITE_HAVE_MPI OFF CACHE INTERNAL "aerolite-train runs data-parallel under mpirun")
  endif()
  target_include_directories(aerolite_trainer PUBLIC ${OpenCV_INCLUDE_DIRS})
  add_executable(aerolite-train tools/aerolite_train.cpp)
  target_link_libraries(aerolite-train PRIVATE aerolite_trainer aerolite_cli)
  add_executable(aerolite-val tools/aerolite_val.cpp)
  target_link_libraries(aerolite-val PRIVATE aerolite_trainer aerolite_cli nlohmann_json::nlohmann_json)
  add_executable(aerolite-select tools/aerolite_select.cpp)
  target_link_libraries(aerolite-select PRIVATE aerolite_data aerolite_infer aerolite_cli ${OpenCV_LIBS})
endif()
