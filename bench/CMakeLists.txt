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
