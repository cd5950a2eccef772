add_executable(calmon calmon.cpp)
target_link_libraries(calmon PRIVATE calmon::app calmon::sim CLI11::CLI11 calmon::warnings)
install(TARGETS calmon RUNTIME DESTINATION bin)

add_executable(calmon-publish calmon_publish.cpp)
target_link_libraries(calmon-publish PRIVATE calmon::app calmon::sim calmon::transport CLI11::CLI11 calmon::warnings)
add_executable(calmon-console calmon_console.cpp)
target_link_libraries(calmon-console PRIVATE calmon::transport CLI11::CLI11 calmon::warnings)
install(TARGETS calmon-publish calmon-console RUNTIME DESTINATION bin)
