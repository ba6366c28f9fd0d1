include(GoogleTest)
function(tp_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE tp_warnings GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE TP_DATA_DIR_DEFAULT="${TP_DATA_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
endfunction()

tp_test(calibration_test calibration_test.cpp)
target_link_libraries(calibration_test PRIVATE tp_core opencv_core opencv_calib3d)

tp_test(capture_test capture_test.cpp)
target_link_libraries(capture_test PRIVATE tp_core)

tp_test(capture_stream_test capture_stream_test.cpp)
target_link_libraries(capture_stream_test PRIVATE tp_server)

tp_test(pacer_test pacer_test.cpp)
target_link_libraries(pacer_test PRIVATE tp_server)

tp_test(tools_test tools_test.cpp)
target_link_libraries(tools_test PRIVATE tp_server)
target_compile_definitions(tools_test PRIVATE TP_CAPTURE_BIN="$<TARGET_FILE:tp-capture>"
  TP_RECON_BIN="$<TARGET_FILE:tp-recon>" TP_CALIB_BIN="$<TARGET_FILE:tp-calib>")
add_dependencies(tools_test tp-capture tp-recon tp-calib)

tp_test(feedback_scene_test feedback_scene_test.cpp)
target_link_libraries(feedback_scene_test PRIVATE tp_client tp_scene tp_wire)

tp_test(recon_test recon_test.cpp)
target_link_libraries(recon_test PRIVATE tp_core)

tp_test(recon_figure_test recon_figure_test.cpp)
target_link_libraries(recon_figure_test PRIVATE tp_core)

tp_test(raster_test raster_test.cpp)
target_link_libraries(raster_test PRIVATE tp_core)

tp_test(image_processing_test image_processing_test.cpp)
target_link_libraries(image_processing_test PRIVATE tp_core)

tp_test(avatar_codec_test avatar_codec_test.cpp)
target_link_libraries(avatar_codec_test PRIVATE tp_core tp_wire)

tp_test(grid_codec_test grid_codec_test.cpp)
target_link_libraries(grid_codec_test PRIVATE tp_core)

# The decoder fuzz target (libFuzzer needs clang): built and run for 20,000 inputs when clang++
# is installed.
find_program(TP_CLANGXX clang++)
if(TP_CLANGXX)
  add_test(NAME avatar_decode_fuzz COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/run.sh ${CMAKE_BINARY_DIR}/fuzz 20000)
  set_tests_properties(avatar_decode_fuzz PROPERTIES TIMEOUT 900 RUN_SERIAL TRUE)
else()
  message(STATUS "clang++ not found: the decoder fuzz target is not built")
endif()

# The session as separate processes over loopback.
# Each test runs a whole session (several processes): alone (RUN_SERIAL), so the 2-core
# machines are not shared with other tests' processes.
add_executable(session_test session_test.cpp)
target_link_libraries(session_test PRIVATE tp_warnings GTest::gtest_main)
target_compile_definitions(session_test PRIVATE TP_DATA_DIR_DEFAULT="${TP_DATA_DIR}")
gtest_discover_tests(session_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300 RUN_SERIAL TRUE)
target_link_libraries(session_test PRIVATE tp_scene tp_cli tp_wire nlohmann_json::nlohmann_json)
target_compile_definitions(session_test PRIVATE TP_SCENE_SERVER_BIN="$<TARGET_FILE:tp-scene-server>"
  TP_SITE_SERVER_BIN="$<TARGET_FILE:tp-site-server>" TP_CLIENT_BIN="$<TARGET_FILE:tp-client>"
  TP_MONITOR_BIN="$<TARGET_FILE:tp-monitor>" TP_CAPTURE_BIN="$<TARGET_FILE:tp-capture>")
add_dependencies(session_test tp-scene-server tp-site-server tp-client tp-monitor tp-capture)
