# Training framework: losses, metrics, the training loop and its CLIs. Links autograd.
add_library(aerolite_train STATIC src/loss.cpp src/metrics.cpp src/train_config.cpp)
find_package(nlohmann_json 3 REQUIRED)
target_link_libraries(aerolite_train PRIVATE nlohmann_json::nlohmann_json)
target_include_directories(aerolite_train PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_train PUBLIC aerolite_model_train)
