# libFuzzer targets (configure with CMAKE_CXX_COMPILER=clang++-14 -DMCSCAN_BUILD_FUZZ=ON; run scripts/fuzz).
# Each reader's own sources are compiled into its fuzzer so they carry the coverage and sanitizer
# instrumentation; the rest comes from the (uninstrumented) module libraries.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "MCSCAN_BUILD_FUZZ needs clang (e.g. -DCMAKE_CXX_COMPILER=clang++-14)")
endif()

set(src ${CMAKE_SOURCE_DIR}/lib/src)
function(mcscan_fuzzer name)
  cmake_parse_arguments(F "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${CMAKE_CURRENT_SOURCE_DIR}/${name}.cpp ${F_SOURCES})
  target_include_directories(${name} PRIVATE ${CMAKE_SOURCE_DIR}/lib/include ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(${name} PRIVATE ${F_LIBS})
endfunction()

# The targets scripts/fuzz runs, one per reader (docs/robustness.md).
mcscan_fuzzer(fuzz_sequence SOURCES ${src}/ultrasound/sequence.cpp ${src}/ultrasound/sequence_reader.cpp ${src}/ultrasound/deflate.cpp ${src}/geometry/transforms.cpp
              LIBS mcscan::io ZLIB::ZLIB)
mcscan_fuzzer(fuzz_recording SOURCES ${src}/io/recording.cpp ${src}/io/calibration.cpp ${src}/io/opencv_storage.cpp ${src}/io/image.cpp
              LIBS mcscan::io opencv_imgcodecs)
mcscan_fuzzer(fuzz_calibration SOURCES ${src}/io/calibration.cpp ${src}/io/opencv_storage.cpp ${src}/io/hand_eye.cpp LIBS mcscan::io)
mcscan_fuzzer(fuzz_contours SOURCES ${src}/reconstruction/contours.cpp LIBS mcscan::reconstruction)
mcscan_fuzzer(fuzz_probe SOURCES ${src}/ultrasound/probe.cpp ${src}/reconstruction/slices.cpp ${src}/tracking/marker.cpp
              LIBS mcscan::reconstruction mcscan::tracking)
# mesh_io.cpp is the mesh file module's source (libmcscan_mesh.so): compiled in here, with assimp;
# stl_binary.cpp is read_mesh's own binary STL reader (tried first for .stl).
find_package(assimp REQUIRED)
mcscan_fuzzer(fuzz_mesh SOURCES ${src}/reconstruction/mesh_io.cpp ${src}/reconstruction/stl_binary.cpp LIBS mcscan::reconstruction assimp::assimp)
mcscan_fuzzer(fuzz_manifest SOURCES ${src}/pipeline/evaluate_manifest.cpp ${src}/core/limits.cpp LIBS mcscan::core yaml-cpp)
