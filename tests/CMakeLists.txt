# One test executable per module: tests/<module>/*.cpp -> mcscan_test_<module>, registered with CTest.
include(GoogleTest)
file(GLOB test_dirs LIST_DIRECTORIES true ${CMAKE_CURRENT_SOURCE_DIR}/*)
add_library(mcscan_test_support INTERFACE)
target_include_directories(mcscan_test_support INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/support)
# Tests read and write fixtures with OpenCV directly (the library goes through mcscan/io/media.h).
target_link_libraries(mcscan_test_support INTERFACE opencv_imgcodecs opencv_videoio)
target_compile_definitions(mcscan_test_support INTERFACE
  MCSCAN_SHARED_DEFAULT="${MCSCAN_SHARED_DIR}" MCSCAN_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
  MCSCAN_BINARY_DIR="${CMAKE_BINARY_DIR}")
foreach(dir ${test_dirs})
  get_filename_component(mod ${dir} NAME)
  if(NOT IS_DIRECTORY ${dir} OR mod STREQUAL "support")
    continue()
  endif()
  file(GLOB srcs CONFIGURE_DEPENDS ${dir}/*.cpp)
  if(mod STREQUAL "rosbag" AND NOT MCSCAN_HAVE_ROSBAG)
    continue()  # its bags are written with the rosbag C++ API
  endif()
  if(NOT srcs)
    continue()
  endif()
  add_executable(mcscan_test_${mod} ${srcs})
  # Each suite links only its own module (so one module's broken build does not stop the others).
  if(TARGET mcscan::${mod})
    set(under_test mcscan::${mod})
  else()
    set(under_test mcscan::pipeline mcscan::live)
  endif()
  target_link_libraries(mcscan_test_${mod} PRIVATE ${under_test} mcscan_test_support
                        GTest::gtest GTest::gmock GTest::gmock_main mcscan::warnings)
  set_target_properties(mcscan_test_${mod} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  mcscan_module_link_depends(mcscan_test_${mod})  # relinked when a module's exports change
  gtest_discover_tests(mcscan_test_${mod} TEST_PREFIX "${mod}." DISCOVERY_TIMEOUT 60
                       PROPERTIES ENVIRONMENT "MCSCAN_BIN=${CMAKE_BINARY_DIR}/bin/mcscan")
endforeach()

# The mesh tests check GLB files with assimp's own reader (units, extensions).
find_package(assimp REQUIRED)
if(TARGET mcscan_test_reconstruction)
  target_link_libraries(mcscan_test_reconstruction PRIVATE assimp::assimp)
endif()
# The Farneback test compares with OpenCV's own (opencv_video, which mcscan loads as a module).
if(TARGET mcscan_test_motion)
  target_link_libraries(mcscan_test_motion PRIVATE opencv_video)
endif()
# The Slicer scene test parses the MRML back with tinyxml2.
find_package(tinyxml2 REQUIRED)
if(TARGET mcscan_test_io)
  target_link_libraries(mcscan_test_io PRIVATE tinyxml2::tinyxml2)
endif()
# The CLI suite runs the mcscan executable.
if(TARGET mcscan_test_cli)
  add_dependencies(mcscan_test_cli mcscan)
endif()
# The rosbag suite writes its bags with the rosbag C++ API (ros_*.cpp: C++17, as lib/src/rosbag),
# runs the mcscan executable and the replay camera.
if(TARGET mcscan_test_rosbag)
  file(GLOB ros_test_srcs ${CMAKE_CURRENT_SOURCE_DIR}/rosbag/ros_*.cpp)
  set_source_files_properties(${ros_test_srcs} PROPERTIES COMPILE_OPTIONS "-std=c++17")
  target_link_libraries(mcscan_test_rosbag PRIVATE mcscan_rosbag_deps mcscan::live)
  add_dependencies(mcscan_test_rosbag mcscan)
endif()
