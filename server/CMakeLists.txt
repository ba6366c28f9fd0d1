# tp-site-server and its parts. So far: the capture input over gRPC (CaptureIngest).
add_library(tp_server STATIC capture_ingest.cpp capture_stream_client.cpp)
target_include_directories(tp_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_server PUBLIC tp_wire tp_core PRIVATE tp_warnings)
