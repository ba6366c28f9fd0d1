cmake_minimum_required(VERSION 3.25)
project(telepresence VERSION 0.1.0 LANGUAGES C CXX)

# Release unless told otherwise: the benchmarks and the main job must be fast.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(TP_BUILD_TESTS "Build the unit and integration tests" ON)
option(TP_BUILD_BENCH "Build the benchmarks" ON)
option(TP_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(TP_NATIVE "Compile for the build machine's CPU (-march=native); off keeps binaries portable" OFF)
set(TP_DATA_DIR "" CACHE PATH "Folder with the third-party test data (shared/data); tests needing it skip when empty")

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(TpCompilerFlags)
include(TpDependencies)

enable_testing()

add_subdirectory(proto)
add_subdirectory(reconstruction)
add_subdirectory(server)
add_subdirectory(client)
add_subdirectory(scene_server)
add_subdirectory(tools)
if(TP_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(TP_BUILD_BENCH)
  add_subdirectory(bench)
endif()
