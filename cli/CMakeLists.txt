file(GLOB cli_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp ${CMAKE_CURRENT_SOURCE_DIR}/commands/*.cpp)
add_executable(mcscan ${cli_srcs})
target_link_libraries(mcscan PRIVATE mcscan::pipeline mcscan::live CLI11::CLI11 mcscan::warnings)
target_compile_definitions(mcscan PRIVATE MCSCAN_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
mcscan_module_link_depends(mcscan)  # exports what the hardware and bag modules call

# `cmake --install build [--prefix P]`: P/bin/mcscan, its modules in P/lib/mcscan, and its data (probes, markers, dVRK
# kinematics, breathing traces) in P/share/mcscan, where mcscan::data_dir() looks first (next to
# the executable), and the HTML report template (with its npm libraries when fetched) in
# P/share/mcscan/report. The installed binary reads no file of the source tree.
install(TARGETS mcscan RUNTIME DESTINATION bin)
# The modules loaded on first use (mcscan/io/module.h) in P/lib/mcscan, where mcscan looks first
# (<exe>/../lib/mcscan): codecs, optical flow, mesh files, and the hardware back-ends and bag reader when built.
foreach(module mcscan_media mcscan_video mcscan_mesh mcscan_hw mcscan_rosbag_module)
  if(TARGET ${module})
    install(TARGETS ${module} LIBRARY DESTINATION lib/mcscan)
  endif()
endforeach()
install(DIRECTORY ${CMAKE_SOURCE_DIR}/datasets/ DESTINATION share/mcscan)
install(FILES ${CMAKE_SOURCE_DIR}/report/template.html DESTINATION share/mcscan/report)
install(DIRECTORY ${CMAKE_SOURCE_DIR}/report/node_modules DESTINATION share/mcscan/report OPTIONAL)
