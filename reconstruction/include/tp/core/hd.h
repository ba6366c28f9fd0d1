// Marks functions that compile as host and as CUDA device code, so every per-element kernel
// body is written once (see docs/architecture.md, "one body, two devices").
#pragma once

#if defined(__CUDACC__)
#define TP_HD __host__ __device__ inline
#else
#define TP_HD inline
#endif

#if defined(__CUDACC__)
#include <cuda.h>  // CUDA_VERSION, which GLM's set-up reads
#ifndef GLM_FORCE_CUDA
#define GLM_FORCE_CUDA
#endif
#endif
#include <glm/glm.hpp>
