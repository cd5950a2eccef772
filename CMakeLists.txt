cmake_minimum_required(VERSION 3.25)
project(calmon VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "Real-time background calibration monitor for airborne bathymetric lidar")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(CTest)
list(APPEND CMAKE_MODULE_PATH /usr/share/cmake/geographiclib)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(Boost 1.74 REQUIRED)
find_package(GeographicLib REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json 3.11 REQUIRED)
find_package(CLI11 CONFIG REQUIRED)

# Common warnings, applied per target (no global flags).
add_library(calmon_warnings INTERFACE)
target_compile_options(calmon_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion
                                                 -Wno-sign-conversion)
add_library(calmon::warnings ALIAS calmon_warnings)

add_subdirectory(estimator)
add_subdirectory(sim)
add_subdirectory(transport)
add_subdirectory(daemon)
add_subdirectory(tools)

if(BUILD_TESTING)
  add_subdirectory(tests)
endif()

option(CALMON_BUILD_BENCH "Build the benchmarks" ON)
if(CALMON_BUILD_BENCH)
  add_subdirectory(bench)
endif()
