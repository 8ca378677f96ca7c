find_package(nlohmann_json 3 REQUIRED)

# The model definition (config, graph, block definitions and their primitive program, weights): no autograd, used by training and inference.
add_library(aerolite_model STATIC src/model_config.cpp src/graph.cpp src/blocks.cpp src/program.cpp src/weights.cpp)
target_include_directories(aerolite_model PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_model PUBLIC nn_core PRIVATE nlohmann_json::nlohmann_json)

add_executable(aerolite-info tools/aerolite_info.cpp)
target_link_libraries(aerolite-info PRIVATE aerolite_model aerolite_cli)

if(NOT AEROLITE_INFERENCE_ONLY)
  # The training executor of the same graph (autograd).
  add_library(aerolite_model_train STATIC src/train_model.cpp)
  target_link_libraries(aerolite_model_train PUBLIC aerolite_model nn_autograd)
endif()
