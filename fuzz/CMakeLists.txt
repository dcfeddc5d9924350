# libFuzzer targets (configure with CMAKE_CXX_COMPILER=clang++-14 -DMCSCAN_BUILD_FUZZ=ON; run scripts/fuzz).
# The parser sources are compiled into the fuzzer itself so they carry the coverage instrumentation.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "MCSCAN_BUILD_FUZZ needs clang (e.g. -DCMAKE_CXX_COMPILER=clang++-14)")
endif()

add_executable(fuzz_sequence
  ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_sequence.cpp
  ${CMAKE_SOURCE_DIR}/lib/src/ultrasound/sequence.cpp
  ${CMAKE_SOURCE_DIR}/lib/src/geometry/transforms.cpp)
target_include_directories(fuzz_sequence PRIVATE ${CMAKE_SOURCE_DIR}/lib/include)
target_compile_options(fuzz_sequence PRIVATE -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
target_link_options(fuzz_sequence PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_libraries(fuzz_sequence PRIVATE Eigen3::Eigen opencv_core spdlog::spdlog ZLIB::ZLIB)
