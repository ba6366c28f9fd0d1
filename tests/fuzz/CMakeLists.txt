# The decoder fuzz target, a project of its own: it must be built with clang (libFuzzer), with
# the reconstruction core instrumented too. tests/fuzz/run.sh configures, builds and runs it.
cmake_minimum_required(VERSION 3.20)
project(tp_fuzz CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_BUILD_TYPE RelWithDebInfo)
get_filename_component(TP_ROOT ../.. ABSOLUTE BASE_DIR ${CMAKE_CURRENT_SOURCE_DIR})
include(${TP_ROOT}/cmake/TpDependencies.cmake)
set(flags -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
file(GLOB core_sources ${TP_ROOT}/reconstruction/src/*/*.cpp)
# The vector kernels need their own -m flags; the portable kernel is enough here.
list(FILTER core_sources EXCLUDE REGEX "integrate_avx")
add_library(tp_core_fuzz STATIC ${core_sources})
target_include_directories(tp_core_fuzz PUBLIC ${TP_ROOT}/reconstruction/include)
target_compile_options(tp_core_fuzz PRIVATE ${flags} -fno-trapping-math -fno-math-errno)
target_link_libraries(tp_core_fuzz PUBLIC glm::glm Threads::Threads zstd::libzstd_shared libjpeg-turbo::turbojpeg
                      nlohmann_json::nlohmann_json assimp::assimp opencv_core opencv_imgproc opencv_imgcodecs)
add_executable(avatar_decode_fuzz avatar_decode_fuzz.cpp)
target_compile_options(avatar_decode_fuzz PRIVATE ${flags})
target_link_libraries(avatar_decode_fuzz PRIVATE tp_core_fuzz)
target_link_options(avatar_decode_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
