# Benchmarks of the hot paths (Google Benchmark). Run: build/bench/core_bench
add_executable(core_bench core_bench.cpp)
target_link_libraries(core_bench PRIVATE tp_core tp_warnings benchmark::benchmark benchmark::benchmark_main)

# The geometry pipeline's table: modes x viewing situations x threads.
add_executable(recon_bench recon_bench.cpp)
target_link_libraries(recon_bench PRIVATE tp_core tp_cli tp_warnings)

# Pre-blended textures and the avatar codec: per mode, or the geometry codec on a mesh file.
add_executable(codec_bench codec_bench.cpp)
target_link_libraries(codec_bench PRIVATE tp_core tp_cli tp_warnings)

# A one-to-two session per mode over loopback: frames/s, RTT, Mbit/s per client.
add_executable(session_bench session_bench.cpp)
target_link_libraries(session_bench PRIVATE tp_cli tp_warnings nlohmann_json::nlohmann_json)
target_compile_definitions(session_bench PRIVATE TP_SESSION_BIN="$<TARGET_FILE:tp-session>" TP_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
add_dependencies(session_bench tp-session)

# Every stage of one frame repeated on the same input: min and median (comparing two builds).
add_executable(stage_bench stage_bench.cpp)
target_link_libraries(stage_bench PRIVATE tp_core tp_cli tp_warnings)

# In-process A/B of two builds of the library (tools/ab_compare.sh links an older commit's
# library, built in namespace tpbase, as the base side). ab_self pairs this tree with itself:
# the noise floor of the method, and the check that the driver builds and runs.
foreach(side base new)
  add_library(ab_side_${side} OBJECT ab/ab_side.cpp)
  target_compile_definitions(ab_side_${side} PRIVATE AB_SIDE=${side})
  target_include_directories(ab_side_${side} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(ab_side_${side} PRIVATE tp_core tp_warnings)
endforeach()
add_executable(ab_self ab/ab_main.cpp $<TARGET_OBJECTS:ab_side_base> $<TARGET_OBJECTS:ab_side_new>)
target_link_libraries(ab_self PRIVATE tp_core tp_cli tp_warnings)
if(TP_BUILD_TESTS)
  # The A/A run of the whole codec workload: both sides build, run and give equal digests.
  add_test(NAME ab_self_codec COMMAND ab_self --workload codec --mode 1 --repeats 1 --frames 1)
  set_tests_properties(ab_self_codec PROPERTIES TIMEOUT 300)
endif()
