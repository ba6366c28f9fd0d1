# Command-line tools and the helpers they share.
add_library(tp_cli STATIC cli.cpp preview.cpp)
target_include_directories(tp_cli PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_cli PUBLIC tp_core PRIVATE tp_warnings opencv_core opencv_imgproc opencv_imgcodecs)

add_executable(tp-capture tp_capture.cpp)
target_link_libraries(tp-capture PRIVATE tp_cli tp_server tp_core tp_warnings)

add_executable(tp-calib tp_calib.cpp)
target_link_libraries(tp-calib PRIVATE tp_cli tp_core tp_warnings)

add_executable(tp-recon tp_recon.cpp)
target_link_libraries(tp-recon PRIVATE tp_cli tp_core tp_warnings)
