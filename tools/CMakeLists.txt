# Command-line tools and the helpers they share.
add_library(tp_cli STATIC cli.cpp preview.cpp subprocess.cpp)
target_include_directories(tp_cli PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_cli PUBLIC tp_core PRIVATE tp_warnings opencv_core opencv_imgproc opencv_imgcodecs)

add_executable(tp-capture tp_capture.cpp)
target_link_libraries(tp-capture PRIVATE tp_cli tp_server tp_core tp_warnings)

add_executable(tp-calib tp_calib.cpp)
target_link_libraries(tp-calib PRIVATE tp_cli tp_core tp_warnings)

add_executable(tp-recon tp_recon.cpp)
target_link_libraries(tp-recon PRIVATE tp_cli tp_core tp_warnings)

# Hosts a whole session from a session file; finds the other processes where the build put them.
add_executable(tp-session tp_session.cpp)
target_link_libraries(tp-session PRIVATE tp_cli tp_client tp_warnings nlohmann_json::nlohmann_json)
target_compile_definitions(tp-session PRIVATE TP_SCENE_SERVER_BIN="$<TARGET_FILE:tp-scene-server>"
  TP_SITE_SERVER_BIN="$<TARGET_FILE:tp-site-server>" TP_CLIENT_BIN="$<TARGET_FILE:tp-client>")
add_dependencies(tp-session tp-scene-server tp-site-server tp-client)
