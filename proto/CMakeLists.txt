# The wire protocol: one library with the generated Protobuf and gRPC code of proto/tp/v1.
set(TP_PROTO_FILES
  ${CMAKE_CURRENT_SOURCE_DIR}/tp/v1/common.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/tp/v1/capture.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/tp/v1/avatar.proto
  ${CMAKE_CURRENT_SOURCE_DIR}/tp/v1/scene.proto)

add_library(tp_proto STATIC ${TP_PROTO_FILES})
set(TP_PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR}/gen)
file(MAKE_DIRECTORY ${TP_PROTO_OUT})
target_link_libraries(tp_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_include_directories(tp_proto PUBLIC ${TP_PROTO_OUT})
protobuf_generate(TARGET tp_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${TP_PROTO_OUT})
protobuf_generate(TARGET tp_proto LANGUAGE grpc
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>"
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${TP_PROTO_OUT})

# Conversions between the core's types and the messages, with receiver-side validation.
add_library(tp_wire STATIC wire/capture_wire.cpp wire/feedback_wire.cpp wire/avatar_wire.cpp wire/serve.cpp)
target_include_directories(tp_wire PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tp_wire PUBLIC tp_proto tp_core PRIVATE tp_warnings)
