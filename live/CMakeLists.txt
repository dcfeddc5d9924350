# The live runner: back-end interfaces (Robot, StereoSource, UltrasoundSource), their simulated
# and hardware implementations, and the session loop. Built on the library.
file(GLOB_RECURSE live_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
if(live_srcs)
  add_library(mcscan_live STATIC ${live_srcs})
  target_include_directories(mcscan_live PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(mcscan_live PUBLIC mcscan::pipeline PRIVATE mcscan::warnings)
else()
  add_library(mcscan_live INTERFACE)
  target_include_directories(mcscan_live INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(mcscan_live INTERFACE mcscan::pipeline)
endif()
add_library(mcscan::live ALIAS mcscan_live)
