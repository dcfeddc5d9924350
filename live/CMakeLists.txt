# The live runner: back-end interfaces (Robot, StereoSource, UltrasoundSource), their simulated
# and hardware implementations, the served simulator, and the session loop. Built on the library.
# Hardware files by name: src/**/ros_*.cpp need ROS 1, src/**/igtl_*.cpp need OpenIGTLink
# (cmake/mcscan_ros1.cmake). They are not in mcscan_live but in the hardware module
# libmcscan_hw.so (entry: hw_module/entry.cpp, table: src/backends/hw_api.h), loaded by the first
# hardware back-end or served part, so that roscpp, log4cxx, boost and OpenIGTLink cost nothing at
# start-up (docs/performance.md "Start-up"); left out when their middleware was not found.
file(GLOB_RECURSE live_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
set(hw_srcs ${live_srcs})
list(FILTER live_srcs EXCLUDE REGEX "/(ros|igtl)_[^/]*\\.cpp$")
list(FILTER hw_srcs INCLUDE REGEX "/(ros|igtl)_[^/]*\\.cpp$")
if(NOT MCSCAN_HAVE_ROS1)
  list(FILTER hw_srcs EXCLUDE REGEX "/ros_[^/]*\\.cpp$")
endif()
if(NOT MCSCAN_HAVE_IGTL)
  list(FILTER hw_srcs EXCLUDE REGEX "/igtl_[^/]*\\.cpp$")
endif()
add_library(mcscan_live STATIC ${live_srcs})
target_include_directories(mcscan_live PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(mcscan_live PUBLIC mcscan::pipeline mcscan::rosbag PRIVATE mcscan::warnings)
target_compile_definitions(mcscan_live PRIVATE MCSCAN_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
add_library(mcscan::live ALIAS mcscan_live)

if(hw_srcs)
  add_library(mcscan_hw MODULE ${hw_srcs} ${CMAKE_CURRENT_SOURCE_DIR}/hw_module/entry.cpp)
  set_target_properties(mcscan_hw PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/mcscan
                        CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
  # mcscan's headers and their libraries' usage requirements, not the (static) libraries themselves.
  target_include_directories(mcscan_hw PRIVATE $<TARGET_PROPERTY:mcscan_live,INTERFACE_INCLUDE_DIRECTORIES>)
  target_compile_definitions(mcscan_hw PRIVATE $<TARGET_PROPERTY:mcscan_live,INTERFACE_COMPILE_DEFINITIONS>)
  target_link_libraries(mcscan_hw PRIVATE opencv_core opencv_imgproc spdlog::spdlog Threads::Threads mcscan::warnings)
  if(MCSCAN_HAVE_ROS1)
    target_link_libraries(mcscan_hw PRIVATE mcscan_ros1)
    target_compile_definitions(mcscan_live PRIVATE MCSCAN_HAVE_ROS1)
    # ROS 1 (Noetic) message headers need std::allocator<void>::rebind, removed in C++20: the files
    # that include them are C++17 (they include only C++17-clean mcscan headers).
    set(ros_srcs ${hw_srcs})
    list(FILTER ros_srcs INCLUDE REGEX "/ros_[^/]*\\.cpp$")
    set_source_files_properties(${ros_srcs} PROPERTIES COMPILE_OPTIONS "-std=c++17")
  endif()
  if(MCSCAN_HAVE_IGTL)
    target_link_libraries(mcscan_hw PRIVATE mcscan_igtl)
    target_compile_definitions(mcscan_live PRIVATE MCSCAN_HAVE_IGTL)
  endif()
  mcscan_module_exports(mcscan_hw mcscan_live)
endif()
