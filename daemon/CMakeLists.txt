# Application layer: configuration, replay files, reports. Later also the daemon calmond.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS src/default_config.toml)
file(READ src/default_config.toml CALMON_DEFAULT_CONFIG)
configure_file(src/default_config.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/default_config.cpp @ONLY)

add_library(calmon_app
  src/assess_report.cpp
  src/atomic_file.cpp
  src/config.cpp
  src/las.cpp
  src/replay.cpp
  src/report.cpp
  src/sortie_log.cpp
  src/sortie_report.cpp
  src/svg_plot.cpp
  src/track.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/default_config.cpp
)
add_library(calmon::app ALIAS calmon_app)
target_include_directories(calmon_app PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(calmon_app SYSTEM PRIVATE /usr/include/libfccp)
target_compile_features(calmon_app PUBLIC cxx_std_20)
target_link_libraries(calmon_app PUBLIC calmon::estimator nlohmann_json::nlohmann_json
                                 PRIVATE tomlplusplus::tomlplusplus calmon::warnings)
# The fccp header's own strncpy into its fixed error buffer warns when inlined here.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set_source_files_properties(src/replay.cpp PROPERTIES COMPILE_OPTIONS -Wno-stringop-truncation)
endif()

find_package(spdlog REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
pkg_check_modules(SQLITE3 REQUIRED IMPORTED_TARGET sqlite3)
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)

# The history store across sorties: SQLite (the default) and PostgreSQL (a fleet server).
add_library(calmon_history src/history.cpp src/history_sqlite.cpp src/history_postgres.cpp)
add_library(calmon::history ALIAS calmon_history)
target_link_libraries(calmon_history PUBLIC calmon::app PRIVATE PkgConfig::SQLITE3 PkgConfig::LIBPQ calmon::warnings)

# The daemon's parts that need no event loop: the ingest queue and the sortie record (they render
# DDS messages, so they sit beside transport). Unit-tested on their own.
add_library(calmon_daemon_core src/ingest_queue.cpp src/sortie_record.cpp)
add_library(calmon::daemon_core ALIAS calmon_daemon_core)
target_link_libraries(calmon_daemon_core PUBLIC calmon::app calmon::history calmon::transport PRIVATE calmon::warnings)

add_executable(calmond src/calmond.cpp src/service.cpp)
target_link_libraries(calmond PRIVATE calmon::daemon_core spdlog::spdlog PkgConfig::SYSTEMD CLI11::CLI11
                                      calmon::warnings)
install(TARGETS calmond RUNTIME DESTINATION sbin)
