# One static library per module: lib/src/<module>/*.cpp, headers in lib/include/mcscan/<module>/.
# Heavy template code (PCL, CGAL) stays inside planning and reconstruction.
function(mcscan_module name)
  cmake_parse_arguments(M "" "EXCLUDE" "PUBLIC;PRIVATE" ${ARGN})
  file(GLOB_RECURSE srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${name}/*.cpp)
  if(M_EXCLUDE)  # sources built elsewhere (a module loaded on first use)
    list(FILTER srcs EXCLUDE REGEX "${M_EXCLUDE}")
  endif()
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
# OpenCV without imgcodecs and videoio: those two pull in ~250 shared libraries (FFmpeg,
# GStreamer, GDAL) and live in the codec module mcscan_media, loaded on first use (mcscan/io/media.h).
# opencv_video (Lucas-Kanade) pulls in dnn and protobuf (~12 ms of start-up): it is linked into the
# optical-flow module mcscan_video, loaded on the first call (mcscan/stereo/lk_flow.h).
set(MCSCAN_OPENCV_LIBS opencv_core opencv_imgproc opencv_calib3d opencv_features2d)
# tinyxml2: OpenCV's XML calibrations (io) and PLUS device-set XML (ultrasound).
find_package(tinyxml2 REQUIRED)
mcscan_module(io PUBLIC mcscan::geometry ${MCSCAN_OPENCV_LIBS} yaml-cpp nlohmann_json::nlohmann_json ${CMAKE_DL_LIBS}
              PRIVATE tinyxml2::tinyxml2)
add_library(mcscan_media MODULE ${CMAKE_CURRENT_SOURCE_DIR}/media/mcscan_media.cpp)
target_link_libraries(mcscan_media PRIVATE opencv_core opencv_imgcodecs opencv_videoio mcscan::warnings)
set_target_properties(mcscan_media PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/mcscan
                      CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_compile_definitions(mcscan_io PRIVATE MCSCAN_MODULE_DIR="${CMAKE_BINARY_DIR}/lib/mcscan")
add_dependencies(mcscan_io mcscan_media)
add_library(mcscan_video MODULE ${CMAKE_CURRENT_SOURCE_DIR}/video/mcscan_video.cpp)
target_link_libraries(mcscan_video PRIVATE opencv_core opencv_video mcscan::warnings)
set_target_properties(mcscan_video PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/mcscan
                      CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
add_dependencies(mcscan_io mcscan_video)
mcscan_module(stereo PUBLIC mcscan::io)
mcscan_module(motion PUBLIC mcscan::stereo PRIVATE Ceres::ceres)
# Our Farneback flow agrees with OpenCV's to the bit only without fused multiply-adds.
set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/src/motion/farneback.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
mcscan_module(tracking PUBLIC mcscan::io)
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
# assimp only in the mesh file module libmcscan_mesh.so (mesh_io.cpp), loaded on the first mesh
# file (start-up, docs/performance.md); it calls mcscan code the executables export.
mcscan_module(reconstruction PUBLIC mcscan::ultrasound PRIVATE CGAL::CGAL EXCLUDE "/mesh_io\\.cpp$")
add_library(mcscan_mesh MODULE ${CMAKE_CURRENT_SOURCE_DIR}/src/reconstruction/mesh_io.cpp)
set_target_properties(mcscan_mesh PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/mcscan
                      CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_include_directories(mcscan_mesh PRIVATE $<TARGET_PROPERTY:mcscan_reconstruction,INTERFACE_INCLUDE_DIRECTORIES>)
target_compile_definitions(mcscan_mesh PRIVATE $<TARGET_PROPERTY:mcscan_reconstruction,INTERFACE_COMPILE_DEFINITIONS>)
target_link_libraries(mcscan_mesh PRIVATE assimp::assimp nlohmann_json::nlohmann_json Eigen3::Eigen spdlog::spdlog mcscan::warnings)
mcscan_module_exports(mcscan_mesh mcscan_reconstruction)

# ROS 1 bags in (optional): bag_input.cpp always (the dispatch; "not built" without rosbag). The
# reader, ros_bag.cpp with Debian's rosbag_storage, is the module libmcscan_rosbag.so loaded on the
# first bag (start-up, docs/performance.md), compiled as C++17 (ROS 1 message headers are not C++20).
add_library(mcscan_rosbag STATIC ${CMAKE_CURRENT_SOURCE_DIR}/src/rosbag/bag_input.cpp)
target_include_directories(mcscan_rosbag PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(mcscan_rosbag PUBLIC mcscan::ultrasound PRIVATE mcscan::warnings)
if(MCSCAN_HAVE_ROSBAG)
  target_compile_definitions(mcscan_rosbag PRIVATE MCSCAN_HAVE_ROSBAG)
  add_library(mcscan_rosbag_module MODULE ${CMAKE_CURRENT_SOURCE_DIR}/src/rosbag/ros_bag.cpp)
  set_target_properties(mcscan_rosbag_module PROPERTIES OUTPUT_NAME mcscan_rosbag
                        LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/mcscan
                        CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
  # mcscan's headers and their libraries' usage requirements, not the (static) libraries themselves.
  target_include_directories(mcscan_rosbag_module PRIVATE $<TARGET_PROPERTY:mcscan_rosbag,INTERFACE_INCLUDE_DIRECTORIES>)
  target_compile_definitions(mcscan_rosbag_module PRIVATE $<TARGET_PROPERTY:mcscan_rosbag,INTERFACE_COMPILE_DEFINITIONS>)
  target_link_libraries(mcscan_rosbag_module PRIVATE mcscan_rosbag_deps opencv_core opencv_imgproc spdlog::spdlog
                        mcscan::warnings)
  set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/src/rosbag/ros_bag.cpp PROPERTIES COMPILE_OPTIONS "-std=c++17")
  mcscan_module_exports(mcscan_rosbag_module mcscan_rosbag)
endif()
add_library(mcscan::rosbag ALIAS mcscan_rosbag)

mcscan_module(pipeline PUBLIC mcscan::sim mcscan::planning mcscan::reconstruction mcscan::control mcscan::calibration)
