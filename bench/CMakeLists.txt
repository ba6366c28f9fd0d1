# Benchmarks of the hot paths (Google Benchmark). Run: build/bench/core_bench
add_executable(core_bench core_bench.cpp)
target_link_libraries(core_bench PRIVATE tp_core tp_warnings benchmark::benchmark benchmark::benchmark_main)

# The geometry pipeline's table: modes x viewing situations x threads.
add_executable(recon_bench recon_bench.cpp)
target_link_libraries(recon_bench PRIVATE tp_core tp_cli tp_warnings)

# Pre-blended textures and the avatar codec: per mode, or the geometry codec on a mesh file.
add_executable(codec_bench codec_bench.cpp)
target_link_libraries(codec_bench PRIVATE tp_core tp_cli tp_warnings)
