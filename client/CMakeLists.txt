# tp-client and tp-monitor (issue 5). So far: the per-eye views and group feedback a client sends.
add_library(tp_client STATIC eye_views.cpp)
target_include_directories(tp_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_client PUBLIC tp_core PRIVATE tp_warnings)
