# Training framework: losses, metrics, validation, the training loop and its CLIs. Links autograd.
find_package(nlohmann_json 3 REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)

add_library(aerolite_train STATIC src/loss.cpp src/metrics.cpp src/train_config.cpp)
target_include_directories(aerolite_train PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aerolite_train PUBLIC aerolite_model_train PRIVATE nlohmann_json::nlohmann_json)

# The loop needs the data pipeline (data/) and the inference executor (validation of the EMA model).
if(TARGET aerolite_data)
  add_library(aerolite_trainer STATIC src/validator.cpp src/plots.cpp src/trainer.cpp)
  target_link_libraries(aerolite_trainer PUBLIC aerolite_train aerolite_data aerolite_infer aerolite_plot ${OpenCV_LIBS}
                                         PRIVATE nlohmann_json::nlohmann_json)
  target_include_directories(aerolite_trainer PUBLIC ${OpenCV_INCLUDE_DIRS})
  add_executable(aerolite-train tools/aerolite_train.cpp)
  target_link_libraries(aerolite-train PRIVATE aerolite_trainer aerolite_cli)
  add_executable(aerolite-val tools/aerolite_val.cpp)
  target_link_libraries(aerolite-val PRIVATE aerolite_trainer aerolite_cli nlohmann_json::nlohmann_json)
  add_executable(aerolite-select tools/aerolite_select.cpp)
  target_link_libraries(aerolite-select PRIVATE aerolite_data aerolite_infer aerolite_cli ${OpenCV_LIBS})
endif()
