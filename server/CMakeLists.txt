# tp-site-server and its parts: the capture input over gRPC (CaptureIngest), the newest-capture
# feed, and the Avatar service with the reconstruction core and codec embedded.
add_library(tp_server STATIC capture_ingest.cpp capture_stream_client.cpp frame_recycler.cpp site_server.cpp)
target_include_directories(tp_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_server PUBLIC tp_wire tp_scene tp_core PRIVATE tp_warnings)

add_executable(tp-site-server tp_site_server.cpp)
target_link_libraries(tp-site-server PRIVATE tp_server tp_cli tp_warnings)
