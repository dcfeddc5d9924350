file(GLOB bench_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(src ${bench_srcs})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE mcscan::pipeline opencv_imgcodecs opencv_videoio opencv_video benchmark::benchmark
                        mcscan::warnings)  # opencv_video: the naive baselines' OpenCV Farneback
endforeach()

# Peak memory of NCC over a long sweep, streaming vs in memory (docs/robustness.md): the
# ultrasound module only, no Google Benchmark (it reports its own time and peak RSS).
add_executable(bench_ncc_memory ${CMAKE_CURRENT_SOURCE_DIR}/ncc_memory.cpp)
target_link_libraries(bench_ncc_memory PRIVATE mcscan::ultrasound mcscan::warnings)

# bench_segmentation's default fixtures (overridden by --fixtures DIR).
target_compile_definitions(bench_segmentation PRIVATE MCSCAN_BENCH_FIXTURES="${PROJECT_SOURCE_DIR}/tests/data/segmentation")
