# tp-scene-server (issue 5). So far: the session-ordered shared scene state.
add_library(tp_scene STATIC scene_state.cpp)
target_include_directories(tp_scene PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_scene PUBLIC tp_wire tp_proto PRIVATE tp_warnings)
