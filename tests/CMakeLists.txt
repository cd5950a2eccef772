find_package(GTest REQUIRED)
include(GoogleTest)

# One test executable per unit.
function(calmon_add_test name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ${ARGN} GTest::gtest_main calmon::warnings)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)
endfunction()

calmon_add_test(test_rotation calmon::estimator)
calmon_add_test(test_geodesy calmon::estimator)
calmon_add_test(test_jacobians calmon::estimator)
calmon_add_test(test_trajectory calmon::estimator)
calmon_add_test(test_adjustment calmon::estimator calmon::sim)
calmon_add_test(test_median_histogram calmon::estimator)
calmon_add_test(test_simulator calmon::sim)
calmon_add_test(test_sea calmon::sim)
calmon_add_test(test_sound_speed calmon::estimator)
target_compile_definitions(test_sound_speed PRIVATE CALMON_REAL_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data/real")
calmon_add_test(test_config calmon::app)
calmon_add_test(test_replay calmon::app calmon::sim)
# Real files from other tools (tests/data/real/README.md).
target_compile_definitions(test_replay PRIVATE CALMON_REAL_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data/real")

add_test(NAME cli_roundtrip COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli_roundtrip.sh $<TARGET_FILE:calmon> $<TARGET_FILE:calmond>)
set_tests_properties(cli_roundtrip PROPERTIES LABELS integration)
calmon_add_test(test_stream calmon::estimator calmon::sim)
calmon_add_test(test_window calmon::estimator calmon::sim)
calmon_add_test(test_drift calmon::estimator calmon::sim)

add_test(NAME e2e_daemon COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/e2e_daemon.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(e2e_daemon PROPERTIES LABELS integration TIMEOUT 300)
calmon_add_test(test_sortie_log calmon::app)
calmon_add_test(test_sortie_report calmon::app)
calmon_add_test(test_assess calmon::app calmon::sim)
calmon_add_test(test_las calmon::app calmon::sim)
find_package(PkgConfig REQUIRED)
pkg_check_modules(TEST_LIBPQ REQUIRED IMPORTED_TARGET libpq)
calmon_add_test(test_history calmon::history calmon::daemon_core calmon::sim PkgConfig::TEST_LIBPQ)
# The store's tests again against a real PostgreSQL server that the wrapper starts in a temporary
# directory (Debian's postgresql); skipped (77) with the reason only where its binaries are missing.
add_test(NAME test_history_postgresql
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/with_postgresql.sh $<TARGET_FILE:test_history> --gtest_filter=HistoryStore.*)
set_tests_properties(test_history_postgresql PROPERTIES LABELS unit TIMEOUT 120 SKIP_RETURN_CODE 77)
add_test(NAME history_cli COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/with_postgresql.sh --or-without
                                  ${CMAKE_CURRENT_SOURCE_DIR}/history_cli.sh $<TARGET_FILE:calmon>)
set_tests_properties(history_cli PROPERTIES LABELS integration TIMEOUT 120)

add_test(NAME e2e_default_sortie COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/e2e_default_sortie.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(e2e_default_sortie PROPERTIES LABELS integration TIMEOUT 300)
calmon_add_test(test_daemon_core calmon::daemon_core calmon::sim)
# Over a real Cyclone DDS on loopback.
add_executable(test_transport test_transport.cpp)
target_link_libraries(test_transport PRIVATE calmon::transport GTest::gtest_main calmon::warnings)
gtest_discover_tests(test_transport DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit
                     ENVIRONMENT "CYCLONEDDS_URI=file://${PROJECT_SOURCE_DIR}/deploy/cyclonedds/loopback.xml")

# A hostile DDS peer for the fault suite.
add_executable(calmon-test-peer hostile_peer.cpp)
target_link_libraries(calmon-test-peer PRIVATE calmon::transport CLI11::CLI11 calmon::warnings)
if(NOT CALMON_SANITIZE)  # the package is built from the release build only
  add_test(NAME deb_package COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/deb_package.sh ${PROJECT_BINARY_DIR})
  set_tests_properties(deb_package PROPERTIES LABELS integration TIMEOUT 300 RUN_SERIAL TRUE)
endif()
# The kernels' other clones, on CPUs emulated by QEMU (the native run reaches this CPU's clone
# only). The clones exist in g++'s x86-64 builds only (estimator/src/dispatch.hpp).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64" AND NOT CALMON_SANITIZE)
  add_test(NAME kernel_clone_x86_64_v3 COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/kernel_clones.sh ${PROJECT_BINARY_DIR} max,-avx512f x86-64-v3)
  add_test(NAME kernel_clone_x86_64 COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/kernel_clones.sh ${PROJECT_BINARY_DIR} qemu64 x86-64)
  set_tests_properties(kernel_clone_x86_64_v3 kernel_clone_x86_64 PROPERTIES LABELS unit TIMEOUT 300)
endif()
add_test(NAME e2e_journal COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/e2e_journal.sh ${PROJECT_BINARY_DIR})
set_tests_properties(e2e_journal PROPERTIES LABELS integration TIMEOUT 60 SKIP_RETURN_CODE 77 RUN_SERIAL TRUE)
add_test(NAME e2e_faults COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/e2e_faults.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(e2e_faults PROPERTIES LABELS integration TIMEOUT 400)
add_test(NAME e2e_security COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/e2e_security.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(e2e_security PROPERTIES LABELS integration TIMEOUT 300)
add_test(NAME e2e_multibeam COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/e2e_multibeam.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(e2e_multibeam PROPERTIES LABELS integration TIMEOUT 300)

# The long end-to-end tests wait on DDS and real time more than they compute: started first (a
# higher COST), they overlap the unit tests on a fresh clone instead of ending the run alone.
set_tests_properties(e2e_faults PROPERTIES COST 1000)
set_tests_properties(e2e_daemon cli_roundtrip PROPERTIES COST 500)
set_tests_properties(e2e_default_sortie e2e_security e2e_multibeam PROPERTIES COST 300)
