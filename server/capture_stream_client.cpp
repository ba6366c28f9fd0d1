#include "capture_stream_client.h"

#include <grpcpp/grpcpp.h>

#include <chrono>

#include "tp/v1/capture.grpc.pb.h"

namespace tp {

Result<v1::CaptureSummary> stream_capture(const std::string& target, CaptureSource& source,
                                          const CaptureStreamOptions& options,
                                          const std::function<void(int64_t)>& on_frame) {
  grpc::ChannelArguments args;
  args.SetMaxSendMessageSize(wire::kMaxMessageBytes);
  args.SetMaxReceiveMessageSize(wire::kMaxMessageBytes);
  auto channel = grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args);
  if (!channel->WaitForConnected(std::chrono::system_clock::now() +
                                 std::chrono::milliseconds(options.connect_timeout_ms)))
    return Status::error("cannot connect to " + target);
  auto stub = v1::CaptureIngest::NewStub(channel);
  grpc::ClientContext context;
  v1::CaptureSummary summary;
  auto writer = stub->StreamCapture(&context, &summary);
  v1::CaptureMessage msg;
  msg.mutable_hello()->set_site(options.site);
  msg.mutable_hello()->set_frame_rate_hz(source.frame_rate_hz());
  wire::to_proto(source.rig(), msg.mutable_hello()->mutable_rig());
  bool open = writer->Write(msg);
  CaptureFrame frame;
  int64_t sent = 0;
  Status failure;
  while (open && (options.max_frames < 0 || sent < options.max_frames)) {
    auto more = source.next(frame);
    if (!more) {
      failure = more.status();
      break;
    }
    if (!*more) break;
    for (size_t s = 0; s < frame.sensors.size() && open; ++s) {
      msg.Clear();
      Status st = wire::encode_sensor_frame(frame.sensors[s], frame.index, uint32_t(s), options.encoding,
                                            msg.mutable_sensor_frame());
      if (!st.ok()) {
        failure = st;
        open = false;
        break;
      }
      open = writer->Write(msg);  // blocks under flow control: natural back-pressure
    }
    if (open) {
      ++sent;
      if (on_frame) on_frame(sent);
    }
  }
  writer->WritesDone();
  grpc::Status status = writer->Finish();
  if (!status.ok()) return Status::error("site server ended the capture stream: " + status.error_message());
  if (!failure.ok()) return failure;
  return summary;
}

}  // namespace tp
