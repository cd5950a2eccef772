# The only code that includes Cyclone DDS headers.
find_package(CycloneDDS 0.10 REQUIRED)
idlc_generate(TARGET calmon_idl FILES ${PROJECT_SOURCE_DIR}/idl/calmon.idl WARNINGS no-implicit-extensibility)

add_library(calmon_transport src/bus.cpp src/conversion.cpp src/validation.cpp)
add_library(calmon::transport ALIAS calmon_transport)
target_include_directories(calmon_transport PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_features(calmon_transport PUBLIC cxx_std_20)
target_link_libraries(calmon_transport PUBLIC calmon::estimator PRIVATE calmon_idl CycloneDDS::ddsc calmon::warnings)
