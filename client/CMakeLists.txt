# tp-client and tp-monitor: the avatar client (eye views and group feedback come from
# tp_core's tp/recon/eye_views.h) and the monitor's table.
add_library(tp_client STATIC avatar_client.cpp monitor.cpp)
target_include_directories(tp_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_client PUBLIC tp_core tp_scene tp_wire PRIVATE tp_warnings nlohmann_json::nlohmann_json)

add_executable(tp-client tp_client.cpp)
target_link_libraries(tp-client PRIVATE tp_client tp_cli tp_warnings)

add_executable(tp-monitor tp_monitor.cpp)
target_link_libraries(tp-monitor PRIVATE tp_client tp_cli tp_warnings)
