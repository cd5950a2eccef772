# Sortie simulator: known truth for tests, benchmarks and the demo. Pure C++, no I/O.
add_library(calmon_sim src/simulator.cpp src/scenarios.cpp src/sea.cpp)
add_library(calmon::sim ALIAS calmon_sim)
target_include_directories(calmon_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_features(calmon_sim PUBLIC cxx_std_20)
target_link_libraries(calmon_sim PUBLIC calmon::estimator PRIVATE calmon::warnings)
# The sum over wave components vectorises under its `omp simd` (no OpenMP runtime is used).
set_source_files_properties(src/sea.cpp PROPERTIES COMPILE_OPTIONS -fopenmp-simd)
