file(GLOB cli_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp ${CMAKE_CURRENT_SOURCE_DIR}/commands/*.cpp)
add_executable(mcscan ${cli_srcs})
target_link_libraries(mcscan PRIVATE mcscan::pipeline mcscan::live CLI11::CLI11 mcscan::warnings)
target_compile_definitions(mcscan PRIVATE MCSCAN_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
