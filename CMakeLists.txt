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

# Sanitizer builds (tools/test-sanitizers.sh) and the libFuzzer harnesses (tools/fuzz.sh, clang):
# the only global flags, since every object must be instrumented alike.
set(CALMON_SANITIZE "" CACHE STRING "Sanitizers for every target, e.g. address,undefined")
option(CALMON_FUZZ "Build the libFuzzer harnesses in fuzz/ (needs clang)" OFF)
if(CALMON_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "CALMON_FUZZ needs clang: cmake -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_C_COMPILER=clang-14")
  endif()
  set(CALMON_SANITIZE "address,undefined")
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()
if(CALMON_SANITIZE)
  add_compile_options(-fsanitize=${CALMON_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${CALMON_SANITIZE})
  if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    # A sanitizer's report needs file and line, not variables: line tables alone compile window.cpp
    # in 87 s instead of 142 (objects 8 MB instead of 47), which is most of CI's sanitizer build.
    set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -gline-tables-only -DNDEBUG")
    set(CMAKE_C_FLAGS_RELWITHDEBINFO "-O2 -gline-tables-only -DNDEBUG")
  endif()
endif()

add_compile_definitions(CALMON_VERSION="${PROJECT_VERSION}")  # what every program's --version says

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

if(CALMON_FUZZ)
  add_subdirectory(fuzz)
endif()

option(CALMON_BUILD_BENCH "Build the benchmarks" ON)
if(CALMON_BUILD_BENCH)
  add_subdirectory(bench)
endif()

# Installation and the Debian package (cpack -G DEB in the build directory).
include(GNUInstallDirs)
install(FILES daemon/src/default_config.toml DESTINATION /etc/calmon RENAME calmon.toml)
install(FILES deploy/cyclonedds/aircraft-lan.xml DESTINATION /etc/calmon RENAME cyclonedds.xml)
install(FILES deploy/cyclonedds/loopback.xml deploy/cyclonedds/aircraft-lan.xml DESTINATION ${CMAKE_INSTALL_DATADIR}/calmon/cyclonedds)
install(FILES deploy/calmond.service DESTINATION lib/systemd/system)
install(FILES README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
install(FILES deploy/debian/copyright DESTINATION ${CMAKE_INSTALL_DOCDIR})

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME calmon)
set(CPACK_PACKAGE_CONTACT "calmon developers <calmon@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "Real-time background calibration monitor for airborne bathymetric lidar")
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "adduser, tzdata")  # postinst creates the calmon system user with adduser; tzdata: leap seconds
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA ${PROJECT_SOURCE_DIR}/deploy/debian/postinst ${PROJECT_SOURCE_DIR}/deploy/debian/prerm
                                       ${PROJECT_SOURCE_DIR}/deploy/debian/postrm ${PROJECT_SOURCE_DIR}/deploy/debian/conffiles)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION TRUE)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
include(CPack)
