# The reconstruction core: calibration, captures and (later issues) the output-sensitive
# pipeline. No network or GL dependency.
add_library(tp_core STATIC
  src/core/parallel.cpp
  src/core/memory.cpp
  src/core/file_io.cpp
  src/core/image_codec.cpp
  src/calib/camera_model.cpp
  src/calib/sensor_model.cpp
  src/calib/calibration_volumes.cpp
  src/calib/default_rig.cpp
  src/core/mesh.cpp
  src/core/raster_batch.cpp
  src/capture/frame.cpp
  src/capture/recording.cpp
  src/capture/procedural_figure.cpp
  src/capture/mesh_subject.cpp
  src/capture/synth.cpp
  src/capture/datasets.cpp
  src/recon/feedback.cpp
  src/recon/eye_views.cpp
  src/recon/mc_table.cpp
  src/recon/mc_cubes.cpp
  src/recon/lod.cpp
  src/recon/image_processing.cpp
  src/recon/integrate.cpp
  src/recon/texture.cpp
  src/codec/avatar_codec.cpp
  src/codec/grid_codec.cpp
  src/recon/reconstructor.cpp
)
target_include_directories(tp_core PUBLIC include)

# The vector instantiations of the integration kernel, each compiled for its instruction set
# and picked at run time (the rest of the binary stays baseline x86-64).
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64" AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_sources(tp_core PRIVATE src/recon/integrate_avx2.cpp src/recon/integrate_avx512.cpp)
  set_source_files_properties(src/recon/integrate_avx2.cpp PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma")
  # (GCC 12 warns about the undefined source vectors inside its own AVX-512 intrinsics.)
  set_source_files_properties(src/recon/integrate_avx512.cpp PROPERTIES COMPILE_OPTIONS "-mavx512f;-mfma;-Wno-maybe-uninitialized")
  target_compile_definitions(tp_core PRIVATE TP_HAVE_X86_KERNELS)
endif()
target_link_libraries(tp_core
  PUBLIC glm::glm Threads::Threads
  PRIVATE tp_warnings zstd::libzstd_shared libjpeg-turbo::turbojpeg nlohmann_json::nlohmann_json assimp::assimp
          opencv_core opencv_imgproc opencv_imgcodecs)

# The same per-element kernels compiled as CUDA device code (one body, two devices). No GPU is
# needed to build it; a CUDA backend links these launchers.
if(CMAKE_CUDA_COMPILER)
  add_library(tp_cuda_kernels OBJECT cuda/kernels_check.cu)
  target_include_directories(tp_cuda_kernels PRIVATE include)
  target_link_libraries(tp_cuda_kernels PRIVATE glm::glm)
  target_compile_options(tp_cuda_kernels PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:-diag-suppress=20012>)
endif()
