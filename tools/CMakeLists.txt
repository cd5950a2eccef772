add_executable(calmon calmon.cpp history_cli.cpp)
target_link_libraries(calmon PRIVATE calmon::app calmon::history calmon::sim CLI11::CLI11 calmon::warnings)
install(TARGETS calmon RUNTIME DESTINATION bin)

add_executable(calmon-publish calmon_publish.cpp)
target_link_libraries(calmon-publish PRIVATE calmon::app calmon::sim calmon::transport CLI11::CLI11 calmon::warnings)
add_executable(calmon-console calmon_console.cpp)
target_link_libraries(calmon-console PRIVATE calmon::transport CLI11::CLI11 calmon::warnings)
install(TARGETS calmon-publish calmon-console RUNTIME DESTINATION bin)

# Man pages from each program's --help and --version (help2man, a Debian package): calmond in
# section 8 (a daemon), the others in section 1. Not in a sanitizer build (nothing is packaged
# from it, and its programs print leak reports at exit).
if(NOT CALMON_SANITIZE)
include(GNUInstallDirs)
find_program(HELP2MAN help2man REQUIRED)
set(calmon_man_pages)
foreach(spec "calmon|1|offline calibration and the simulator" "calmon-publish|1|INS and laser returns over DDS"
             "calmon-console|1|the operator's live calibration table" "calmond|8|the calibration monitor daemon")
  string(REPLACE "|" ";" parts "${spec}")
  list(GET parts 0 prog)
  list(GET parts 1 section)
  list(GET parts 2 what)
  set(page ${CMAKE_CURRENT_BINARY_DIR}/${prog}.${section})
  add_custom_command(OUTPUT ${page}
                     COMMAND ${HELP2MAN} --no-info --section=${section} --name=${what} --output=${page} $<TARGET_FILE:${prog}>
                     DEPENDS ${prog} VERBATIM COMMENT "man page ${prog}(${section})")
  list(APPEND calmon_man_pages ${page})
  install(FILES ${page} DESTINATION ${CMAKE_INSTALL_MANDIR}/man${section})
endforeach()
add_custom_target(man_pages ALL DEPENDS ${calmon_man_pages})
endif()
