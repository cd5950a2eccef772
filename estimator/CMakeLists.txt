# Pure estimation core: C++20, Eigen, GeographicLib and Boost.Math only. No DDS, Asio, files or logging.
add_library(calmon_estimator
  src/params.cpp
  src/rotation.cpp
  src/geodesy.cpp
  src/sensor_model.cpp
  src/sound_speed.cpp
  src/trajectory.cpp
  src/observation.cpp
  src/adjustment.cpp
  src/normal_equations.cpp
  src/block_statistics.cpp
  src/stream.cpp
  src/window.cpp
  src/drift.cpp
  src/monitor.cpp
  src/assess.cpp
  src/trend.cpp
  src/memory.cpp
  src/dispatch.cpp
)
add_library(calmon::estimator ALIAS calmon_estimator)
target_include_directories(calmon_estimator PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(calmon_estimator SYSTEM PUBLIC ${GeographicLib_INCLUDE_DIRS})
target_compile_features(calmon_estimator PUBLIC cxx_std_20)
# calmon never reads errno from maths functions; this lets sqrt inline and sin/cos fuse.
target_compile_options(calmon_estimator PRIVATE -fno-math-errno)
# The per-return kernels hold four doubles in GCC's 32-byte vectors (normal_equations.cpp,
# observation.cpp); their helpers are inlined and never cross an ABI boundary, so g++'s note
# that such a vector is passed differently without AVX (-Wpsabi) does not apply. It is reported
# for their template instances after the end of the unit, where no pragma reaches.
target_compile_options(calmon_estimator PRIVATE -Wno-psabi)
target_link_libraries(calmon_estimator PUBLIC Eigen3::Eigen ${GeographicLib_LIBRARIES} Boost::headers
                                       PRIVATE calmon::warnings)
