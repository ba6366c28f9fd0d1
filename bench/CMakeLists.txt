# Benchmarks of the hot paths (Google Benchmark). Run: build/bench/core_bench
add_executable(core_bench core_bench.cpp)
target_link_libraries(core_bench PRIVATE tp_core tp_warnings benchmark::benchmark benchmark::benchmark_main)
