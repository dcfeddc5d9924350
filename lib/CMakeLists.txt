# One static library per module: lib/src/<module>/*.cpp, headers in lib/include/mcscan/<module>/.
# Heavy template code (PCL, CGAL) stays inside planning and reconstruction.
function(mcscan_module name)
  cmake_parse_arguments(M "" "" "PUBLIC;PRIVATE" ${ARGN})
  file(GLOB_RECURSE srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${name}/*.cpp)
  if(srcs)
    add_library(mcscan_${name} STATIC ${srcs})
    target_include_directories(mcscan_${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
    target_link_libraries(mcscan_${name} PUBLIC ${M_PUBLIC} PRIVATE ${M_PRIVATE} mcscan::warnings)
  else() # header-only so far
    add_library(mcscan_${name} INTERFACE)
    target_include_directories(mcscan_${name} INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
    target_link_libraries(mcscan_${name} INTERFACE ${M_PUBLIC} ${M_PRIVATE})
  endif()
  add_library(mcscan::${name} ALIAS mcscan_${name})
endfunction()

mcscan_module(core PUBLIC spdlog::spdlog Threads::Threads)
target_compile_definitions(mcscan_core PRIVATE MCSCAN_DATASETS_DIR="${CMAKE_SOURCE_DIR}/datasets")
mcscan_module(geometry PUBLIC mcscan::core Eigen3::Eigen)
mcscan_module(io PUBLIC mcscan::geometry ${OpenCV_LIBS} yaml-cpp nlohmann_json::nlohmann_json)
mcscan_module(stereo PUBLIC mcscan::io)
mcscan_module(motion PUBLIC mcscan::stereo PRIVATE Ceres::ceres)
mcscan_module(tracking PUBLIC mcscan::io)
# tinyxml2: PLUS device-set XML (probe calibration, volume reconstruction settings).
find_package(tinyxml2 REQUIRED)
mcscan_module(ultrasound PUBLIC mcscan::io PRIVATE ZLIB::ZLIB tinyxml2::tinyxml2)
# Hand-eye (Ceres) and probe calibration checks (PLUS ImageToProbe against the sequences).
mcscan_module(calibration PUBLIC mcscan::tracking mcscan::ultrasound PRIVATE Ceres::ceres)
mcscan_module(control PUBLIC mcscan::motion)
mcscan_module(sim PUBLIC mcscan::motion mcscan::ultrasound mcscan::tracking)

# PCL: only the planning module sees it.
find_package(PCL QUIET COMPONENTS common kdtree search features)
if(NOT PCL_FOUND)
  message(FATAL_ERROR "PCL not found (Debian: libpcl-dev)")
endif()
mcscan_module(planning PUBLIC mcscan::stereo)
if(TARGET mcscan_planning)
  get_target_property(_type mcscan_planning TYPE)
  if(_type STREQUAL "STATIC_LIBRARY")
    target_include_directories(mcscan_planning SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
    target_compile_definitions(mcscan_planning PRIVATE ${PCL_DEFINITIONS})
    target_link_libraries(mcscan_planning PRIVATE ${PCL_LIBRARIES})
  endif()
endif()

# CGAL and assimp: only the reconstruction module sees them.
find_package(CGAL REQUIRED)
find_package(assimp REQUIRED)
mcscan_module(reconstruction PUBLIC mcscan::ultrasound PRIVATE CGAL::CGAL assimp::assimp)

# ROS 1 bags in (optional): bag_input.cpp always (the dispatch; "not built" without rosbag), ros_*.cpp
# only with Debian's rosbag_storage, compiled as C++17 (ROS 1 message headers are not C++20).
file(GLOB rosbag_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/rosbag/*.cpp)
if(NOT MCSCAN_HAVE_ROSBAG)
  list(FILTER rosbag_srcs EXCLUDE REGEX "/ros_[^/]*\\.cpp$")
endif()
add_library(mcscan_rosbag STATIC ${rosbag_srcs})
target_include_directories(mcscan_rosbag PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(mcscan_rosbag PUBLIC mcscan::ultrasound PRIVATE mcscan::warnings)
if(MCSCAN_HAVE_ROSBAG)
  target_link_libraries(mcscan_rosbag PRIVATE mcscan_rosbag_deps)
  set(ros_srcs ${rosbag_srcs})
  list(FILTER ros_srcs INCLUDE REGEX "/ros_[^/]*\\.cpp$")
  set_source_files_properties(${ros_srcs} PROPERTIES COMPILE_OPTIONS "-std=c++17")
endif()
add_library(mcscan::rosbag ALIAS mcscan_rosbag)

mcscan_module(pipeline PUBLIC mcscan::sim mcscan::planning mcscan::reconstruction mcscan::control mcscan::calibration)
