cmake_minimum_required(VERSION 3.22)
# C is needed by PCL's VTK to find MPI.
project(mcscan VERSION 0.1.0 LANGUAGES C CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

find_program(MCSCAN_CCACHE ccache)
if(MCSCAN_CCACHE)
  set(CMAKE_C_COMPILER_LAUNCHER ${MCSCAN_CCACHE})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${MCSCAN_CCACHE})
endif()

option(MCSCAN_BUILD_TESTS "Build the unit tests" ON)
option(MCSCAN_BUILD_BENCH "Build the benchmarks" ON)
option(MCSCAN_BUILD_FUZZ "Build libFuzzer targets (needs clang)" OFF)
set(MCSCAN_SHARED_DIR "${CMAKE_SOURCE_DIR}/../shared" CACHE PATH "Shared data folder (tests; MCSCAN_SHARED overrides at run time)")

find_package(Threads REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d video videoio features2d)
find_package(Ceres REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
find_package(ZLIB REQUIRED)

# Start-up time: only the shared libraries a binary uses are recorded (docs/performance.md).
add_link_options(LINKER:--as-needed)

add_library(mcscan_warnings INTERFACE)
target_compile_options(mcscan_warnings INTERFACE -Wall -Wextra -Wpedantic -Wno-deprecated-enum-enum-conversion -Wno-deprecated-anon-enum-enum-conversion)
add_library(mcscan::warnings ALIAS mcscan_warnings)

add_subdirectory(lib)
add_subdirectory(live)
# Transitional: live/src/session.cpp still calls cv::imwrite directly; once it calls
# io::write_image (mcscan/io/media.h) this line goes and mcscan no longer loads imgcodecs.
target_link_libraries(mcscan_live PRIVATE opencv_imgcodecs)
add_subdirectory(cli)

if(MCSCAN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
if(MCSCAN_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
if(MCSCAN_BUILD_FUZZ)
  add_subdirectory(fuzz)
endif()
