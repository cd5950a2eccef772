add_executable(calmon calmon.cpp)
target_link_libraries(calmon PRIVATE calmon::app calmon::sim CLI11::CLI11 calmon::warnings)
install(TARGETS calmon RUNTIME DESTINATION bin)
