# Training framework: losses, metrics, the training loop and its CLIs. Links autograd.
add_library(aerolite_train STATIC src/loss.cpp)
target_include_directories(aerolite_train PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_train PUBLIC aerolite_model_train)
