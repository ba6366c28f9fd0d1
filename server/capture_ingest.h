// The site server's capture input over gRPC (tp.v1.CaptureIngest): a capture process streams
// its rig, then one SensorFrame message per sensor and frame; complete frames replace the
// previous one (the newest wins, nothing queues), so reconstruction always sees the latest.
#pragma once

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <optional>

#include "tp/capture/frame.h"
#include "tp/v1/capture.grpc.pb.h"

namespace tp {

struct CaptureIngestStats {
  uint64_t streams = 0;          // accepted capture streams so far
  uint64_t frames = 0;           // complete frames published
  uint64_t frames_dropped = 0;   // incomplete frames replaced by a newer one
  uint64_t bytes = 0;
  uint64_t rejected_streams = 0; // streams ended with an error status
};

class CaptureIngestService final : public v1::CaptureIngest::Service {
 public:
  grpc::Status StreamCapture(grpc::ServerContext* context, grpc::ServerReader<v1::CaptureMessage>* reader,
                             v1::CaptureSummary* summary) override;

  // Waits until a frame with index > after_index is published (or the timeout passes), then
  // returns the newest one with its rig; nullptr on timeout.
  std::shared_ptr<const CaptureFrame> wait_newer(uint64_t after_index, std::chrono::milliseconds timeout,
                                                 SensorRig* rig = nullptr);
  std::optional<SensorRig> rig() const;
  CaptureIngestStats stats() const;

 private:
  grpc::Status reject(grpc::ServerContext* context, grpc::StatusCode code, const std::string& message);

  mutable std::mutex mutex_;
  std::condition_variable published_;
  bool stream_active_ = false;
  std::optional<SensorRig> rig_;
  std::shared_ptr<const CaptureFrame> newest_;
  CaptureIngestStats stats_;
};

}  // namespace tp
