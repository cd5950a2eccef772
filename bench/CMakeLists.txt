# Benchmarks: figures, not pass/fail. Run them all with tools/bench.sh.
add_library(calmon_bench_common STATIC machine.cpp)
target_include_directories(calmon_bench_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_features(calmon_bench_common PUBLIC cxx_std_20)

find_package(Threads REQUIRED)
target_link_libraries(calmon_bench_common PUBLIC Threads::Threads)

add_executable(bench_host bench_host.cpp)
target_link_libraries(bench_host PRIVATE calmon_bench_common calmon::warnings)

add_executable(bench_seed_table bench_seed_table.cpp)
target_link_libraries(bench_seed_table PRIVATE calmon::sim calmon_bench_common calmon::warnings)

add_executable(bench_monitor bench_monitor.cpp)
target_link_libraries(bench_monitor PRIVATE calmon::sim calmon_bench_common Threads::Threads calmon::warnings)

add_executable(bench_dds bench_dds.cpp)
target_link_libraries(bench_dds PRIVATE calmon::sim calmon::transport calmon_bench_common Threads::Threads calmon::warnings)
target_compile_definitions(bench_dds PRIVATE CALMON_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(bench_sea bench_sea.cpp)
target_link_libraries(bench_sea PRIVATE calmon::app calmon::sim calmon_bench_common Threads::Threads calmon::warnings)

add_executable(bench_multibeam bench_multibeam.cpp)
target_link_libraries(bench_multibeam PRIVATE calmon::sim calmon_bench_common calmon::warnings)

add_executable(bench_readers bench_readers.cpp)
target_link_libraries(bench_readers PRIVATE calmon::app calmon::sim calmon_bench_common calmon::warnings)

# calmon's batch against Ceres Solver on the same observations: built when Ceres is installed
# (apt-get install libceres-dev; not needed by anything else).
find_package(Ceres QUIET)
if(Ceres_FOUND)
  add_executable(bench_ceres bench_ceres.cpp)
  target_link_libraries(bench_ceres PRIVATE calmon::sim calmon_bench_common Ceres::ceres calmon::warnings)
  message(STATUS "Ceres ${Ceres_VERSION}: bench_ceres is built")
else()
  message(STATUS "Ceres not found: bench_ceres is not built (apt-get install libceres-dev)")
endif()
