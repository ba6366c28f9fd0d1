# tp-scene-server: sessions, rosters, the session-ordered shared scene, statistics for monitors.
add_library(tp_scene STATIC scene_state.cpp scene_service.cpp session_member.cpp)
target_include_directories(tp_scene PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_scene PUBLIC tp_wire tp_proto PRIVATE tp_warnings)

add_executable(tp-scene-server tp_scene_server.cpp)
target_link_libraries(tp-scene-server PRIVATE tp_scene tp_cli tp_warnings)
