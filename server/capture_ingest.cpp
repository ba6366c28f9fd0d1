#include "capture_ingest.h"

#include <cstdio>

#include "frame_recycler.h"
#include "wire/capture_wire.h"

namespace tp {

grpc::Status CaptureIngestService::reject(grpc::ServerContext* context, grpc::StatusCode code,
                                          const std::string& message) {
  std::fprintf(stderr, "capture-ingest: rejected stream from %s: %s\n", context->peer().c_str(), message.c_str());
  std::lock_guard<std::mutex> lock(mutex_);
  ++stats_.rejected_streams;
  return grpc::Status(code, message);
}

grpc::Status CaptureIngestService::StreamCapture(grpc::ServerContext* context,
                                                 grpc::ServerReader<v1::CaptureMessage>* reader,
                                                 v1::CaptureSummary* summary) {
  v1::CaptureMessage msg;
  if (!reader->Read(&msg)) return reject(context, grpc::StatusCode::INVALID_ARGUMENT, "empty capture stream");
  if (!msg.has_hello()) return reject(context, grpc::StatusCode::INVALID_ARGUMENT, "the first message must be CaptureHello");
  auto rig = wire::from_proto(msg.hello().rig());
  if (!rig) return reject(context, grpc::StatusCode::INVALID_ARGUMENT, "bad rig: " + rig.error());
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (stream_active_)
      return grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, "another capture stream is connected");
    stream_active_ = true;
    rig_ = *rig;
    ++stats_.streams;
  }
  struct Release {
    CaptureIngestService* s;
    ~Release() {
      std::lock_guard<std::mutex> lock(s->mutex_);
      s->stream_active_ = false;
    }
  } release{this};

  const size_t n = rig->sensors.size();
  // (frames recycled once no pipeline holds them: decoded into, they allocate nothing)
  FrameRecycler recycler;
  std::shared_ptr<CaptureFrame> partial;
  std::vector<bool> have(n, false);
  size_t have_count = 0;
  uint64_t last_published = 0;
  bool published_any = false;
  while (reader->Read(&msg)) {
    if (!msg.has_sensor_frame()) return reject(context, grpc::StatusCode::INVALID_ARGUMENT, "CaptureHello sent twice");
    const v1::SensorFrame& sf = msg.sensor_frame();
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stats_.bytes += sf.ByteSizeLong();
      summary->set_bytes_received(summary->bytes_received() + sf.ByteSizeLong());
    }
    if (sf.sensor() >= n)
      return reject(context, grpc::StatusCode::INVALID_ARGUMENT,
                    "sensor index " + std::to_string(sf.sensor()) + " out of range (rig has " + std::to_string(n) + ")");
    if (published_any && sf.frame_index() <= last_published) continue;  // stale: a newer frame is out already
    if (partial && sf.frame_index() != partial->index) {
      if (sf.frame_index() < partial->index) continue;
      // A newer frame starts before the current one completed: drop the incomplete one.
      std::lock_guard<std::mutex> lock(mutex_);
      ++stats_.frames_dropped;
      summary->set_frames_dropped(summary->frames_dropped() + 1);
      recycler.keep(std::move(partial));
    }
    if (!partial) {
      partial = recycler.take();
      partial->index = sf.frame_index();
      partial->timestamp_us = sf.timestamp_us();
      partial->sensors.resize(n);
      std::fill(have.begin(), have.end(), false);
      have_count = 0;
    }
    if (have[sf.sensor()])
      return reject(context, grpc::StatusCode::INVALID_ARGUMENT,
                    "sensor " + std::to_string(sf.sensor()) + " sent twice for frame " + std::to_string(sf.frame_index()));
    Status st = wire::decode_sensor_frame(sf, rig->sensors[sf.sensor()], partial->sensors[sf.sensor()]);
    if (!st.ok())
      return reject(context, grpc::StatusCode::INVALID_ARGUMENT,
                    "frame " + std::to_string(sf.frame_index()) + " sensor " + std::to_string(sf.sensor()) + ": " + st.message());
    partial->timestamp_us = std::min(partial->timestamp_us, sf.timestamp_us());
    have[sf.sensor()] = true;
    if (++have_count == n) {
      last_published = partial->index;
      published_any = true;
      recycler.keep(partial);
      std::shared_ptr<const CaptureFrame> done = std::move(partial);
      {
        std::lock_guard<std::mutex> lock(mutex_);
        newest_ = std::move(done);
        ++stats_.frames;
      }
      summary->set_frames_received(summary->frames_received() + 1);
      published_.notify_all();
    }
  }
  if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "capture stream cancelled");
  return grpc::Status::OK;
}

std::shared_ptr<const CaptureFrame> CaptureIngestService::wait_newer(uint64_t after_index,
                                                                     std::chrono::milliseconds timeout, SensorRig* rig) {
  std::unique_lock<std::mutex> lock(mutex_);
  bool ok = published_.wait_for(lock, timeout, [&] { return newest_ && newest_->index > after_index; });
  if (!ok) return nullptr;
  if (rig && rig_) *rig = *rig_;
  return newest_;
}

std::optional<SensorRig> CaptureIngestService::rig() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return rig_;
}

CaptureIngestStats CaptureIngestService::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return stats_;
}

}  // namespace tp
