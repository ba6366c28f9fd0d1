# Warnings, portability and sanitizer flags shared by every target of the project.
add_library(tp_warnings INTERFACE)
target_compile_options(tp_warnings INTERFACE
  $<$<COMPILE_LANGUAGE:CXX>:-Wall -Wextra -Wpedantic -Wshadow=local -Wno-missing-field-initializers>)

if(TP_NATIVE)
  add_compile_options($<$<COMPILE_LANGUAGE:CXX>:-march=native>)
endif()

if(TP_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

# Floating-point operations never trap and math functions never set errno that anyone reads in
# this project: telling the compiler so lets it if-convert and vectorize the branch-free
# kernels (a square root stays one instruction).
add_compile_options($<$<COMPILE_LANGUAGE:CXX>:-fno-trapping-math> $<$<COMPILE_LANGUAGE:CXX>:-fno-math-errno>)

# OpenMP SIMD only (no runtime): lets `#pragma omp simd` vectorize shared kernels' loops.
add_compile_options($<$<COMPILE_LANGUAGE:CXX>:-fopenmp-simd>)

# GCC's generic tuning replaces the gather instructions of vectorized loops (AVX2, AVX-512) by
# one scalar load and insert per lane; hardware gathers are faster on the CPUs this runs on
# (AMD Zen 4/5, Intel since Skylake). Only instruction choice changes, never the results.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-mtune-ctrl=use_gather TP_HAVE_TUNE_GATHER)
if(TP_HAVE_TUNE_GATHER AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  add_compile_options($<$<COMPILE_LANGUAGE:CXX>:-mtune-ctrl=use_gather>)
endif()
