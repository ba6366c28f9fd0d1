#include "tp/capture/recording.h"

#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "tp/core/file_io.h"
#include "tp/core/image_codec.h"
#include "tp/core/parallel.h"

namespace tp {

using nlohmann::json;

namespace {
constexpr const char* kIndexFormat = "tp.capture.v1";

std::string frame_name(uint64_t index) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%06" PRIu64, index);
  return buf;
}
}  // namespace

std::string recording_depth_path(const std::string& dir, size_t sensor, uint64_t index) {
  return dir + "/sensor" + std::to_string(sensor) + "/depth/" + frame_name(index) + ".png";
}

std::string recording_color_path(const std::string& dir, size_t sensor, uint64_t index, const std::string& ext) {
  return dir + "/sensor" + std::to_string(sensor) + "/color/" + frame_name(index) + "." + ext;
}

Result<std::unique_ptr<RecordingWriter>> RecordingWriter::create(const std::string& dir, const SensorRig& rig,
                                                                 const RecordingWriterOptions& options) {
  TP_RETURN_IF_ERROR(validate_rig(rig));
  if (!(options.frame_rate_hz > 0 && options.frame_rate_hz <= 1000))
    return Status::error("frame rate must be in (0, 1000] Hz");
  if (options.jpeg_quality < 1 || options.jpeg_quality > 100) return Status::error("JPEG quality must be 1..100");
  for (size_t s = 0; s < rig.sensors.size(); ++s) {
    TP_RETURN_IF_ERROR(make_dirs(dir + "/sensor" + std::to_string(s) + "/depth"));
    TP_RETURN_IF_ERROR(make_dirs(dir + "/sensor" + std::to_string(s) + "/color"));
  }
  TP_RETURN_IF_ERROR(save_rig_json(dir + "/rig.json", rig));
  std::unique_ptr<RecordingWriter> w(new RecordingWriter);
  w->dir_ = dir;
  w->rig_ = rig;
  w->options_ = options;
  return w;
}

Status RecordingWriter::write(const CaptureFrame& frame) {
  if (finished_) return Status::error("recording already finished");
  TP_RETURN_IF_ERROR(validate_frame(frame, rig_));
  if (!entries_.empty() && frame.index <= entries_.back().index)
    return Status::error("frame indices must increase");
  const std::string ext = options_.color_format == ColorFileFormat::kJpeg ? "jpg" : "png";
  std::vector<Status> status(frame.sensors.size());
  parallel_for(int64_t(frame.sensors.size()), [&](int64_t s) {
    const SensorImages& im = frame.sensors[s];
    Status st = save_depth_png(recording_depth_path(dir_, s, frame.index), im.depth);
    if (st.ok()) {
      std::string path = recording_color_path(dir_, s, frame.index, ext);
      if (options_.color_format == ColorFileFormat::kJpeg) {
        auto jpg = encode_jpeg(im.color, options_.jpeg_quality);
        st = jpg ? write_file(path, *jpg) : jpg.status();
      } else {
        st = save_png(path, im.color);
      }
    }
    status[s] = st;
  });
  for (const Status& st : status) TP_RETURN_IF_ERROR(st);
  IndexEntry e{frame.index, frame.timestamp_us, {}};
  for (const SensorImages& im : frame.sensors) e.sensor_timestamps_us.push_back(im.timestamp_us);
  entries_.push_back(std::move(e));
  return Status::ok_status();
}

Status RecordingWriter::finish() {
  if (finished_) return Status::ok_status();
  finished_ = true;
  json frames = json::array();
  for (const IndexEntry& e : entries_)
    frames.push_back({{"index", e.index}, {"timestamp_us", e.timestamp_us}, {"sensor_timestamps_us", e.sensor_timestamps_us}});
  json j = {{"format", kIndexFormat},
            {"frame_rate_hz", options_.frame_rate_hz},
            {"sensor_count", rig_.sensors.size()},
            {"depth", "png16_mm"},
            {"color", options_.color_format == ColorFileFormat::kJpeg ? "jpg" : "png"},
            {"frames", frames}};
  std::string text = j.dump(1) + "\n";
  return write_file(dir_ + "/capture.json", text.data(), text.size());
}

RecordingWriter::~RecordingWriter() {
  if (!finished_) {
    Status st = finish();
    if (!st.ok()) std::fprintf(stderr, "recording: %s\n", st.message().c_str());
  }
}

Result<std::unique_ptr<RecordingReader>> RecordingReader::open(const std::string& dir) {
  if (!std::filesystem::is_directory(dir)) return Status::error(dir + ": not a folder");
  auto rig = load_rig_json(dir + "/rig.json");
  if (!rig) return rig.status();
  auto bytes = read_file(dir + "/capture.json");
  if (!bytes) return bytes.status();
  const std::string where = dir + "/capture.json";
  json j = json::parse(bytes->begin(), bytes->end(), nullptr, false);
  if (j.is_discarded() || !j.is_object()) return Status::error(where + ": not valid JSON");
  try {
    if (j.value("format", std::string()) != kIndexFormat)
      return Status::error(where + ": 'format' must be \"" + std::string(kIndexFormat) + "\"");
    std::unique_ptr<RecordingReader> r(new RecordingReader);
    r->dir_ = dir;
    r->rig_ = std::move(*rig);
    r->frame_rate_hz_ = j.at("frame_rate_hz").get<double>();
    if (!(r->frame_rate_hz_ > 0 && r->frame_rate_hz_ <= 1000))
      return Status::error(where + ": frame_rate_hz must be in (0, 1000]");
    if (j.at("sensor_count").get<size_t>() != r->rig_.sensors.size())
      return Status::error(where + ": sensor_count does not match rig.json");
    r->color_ext_ = j.at("color").get<std::string>();
    if (r->color_ext_ != "jpg" && r->color_ext_ != "png")
      return Status::error(where + ": 'color' must be \"jpg\" or \"png\"");
    for (const json& f : j.at("frames")) {
      IndexEntry e;
      e.index = f.at("index").get<uint64_t>();
      e.timestamp_us = f.at("timestamp_us").get<int64_t>();
      e.sensor_timestamps_us = f.at("sensor_timestamps_us").get<std::vector<int64_t>>();
      if (e.sensor_timestamps_us.size() != r->rig_.sensors.size())
        return Status::error(where + ": frame " + std::to_string(e.index) + " has wrong sensor_timestamps_us");
      if (!r->entries_.empty() && e.index <= r->entries_.back().index)
        return Status::error(where + ": frame indices must increase");
      r->entries_.push_back(std::move(e));
    }
    return r;
  } catch (const json::exception& e) {
    return Status::error(where + ": " + e.what());
  }
}

Status RecordingReader::read_into(int64_t i, CaptureFrame& frame) const {
  if (i < 0 || i >= frame_count()) return Status::error("frame " + std::to_string(i) + " out of range");
  const IndexEntry& e = entries_[size_t(i)];
  frame.index = e.index;
  frame.timestamp_us = e.timestamp_us;
  frame.sensors.resize(rig_.sensors.size());
  std::vector<Status> status(rig_.sensors.size());
  parallel_for(int64_t(rig_.sensors.size()), [&](int64_t s) {
    SensorImages& im = frame.sensors[s];
    im.timestamp_us = e.sensor_timestamps_us[s];
    status[s] = load_depth_png_into(recording_depth_path(dir_, s, e.index), im.depth);
    if (status[s].ok()) status[s] = decode_color_file_into(recording_color_path(dir_, s, e.index, color_ext_), im.color);
  });
  for (const Status& st : status) TP_RETURN_IF_ERROR(st);
  return validate_frame(frame, rig_).with_context(dir_ + " frame " + std::to_string(e.index));
}

Result<CaptureFrame> RecordingReader::read(int64_t i) const {
  CaptureFrame frame;
  TP_RETURN_IF_ERROR(read_into(i, frame));
  return frame;
}

PlaybackSource::PlaybackSource(std::unique_ptr<RecordingReader> reader, PlaybackOptions options)
    : reader_(std::move(reader)), options_(options),
      rate_hz_(options.rate_hz > 0 ? options.rate_hz : reader_->frame_rate_hz()) {}

Result<bool> PlaybackSource::next(CaptureFrame& frame) {
  const int64_t n = reader_->frame_count();
  if (n == 0) return false;
  if (produced_ >= n && !options_.loop) return false;
  if (produced_ == 0) start_ = std::chrono::steady_clock::now();
  if (options_.realtime && produced_ > 0)
    std::this_thread::sleep_until(start_ + std::chrono::microseconds(int64_t(std::llround(produced_ * 1e6 / rate_hz_))));
  TP_RETURN_IF_ERROR(reader_->read_into(produced_ % n, frame));
  if (produced_ >= n) {
    // Looping: keep indices and time stamps increasing, as a live source would.
    const int64_t lap = produced_ / n;
    const int64_t period = int64_t(std::llround(n * 1e6 / rate_hz_));
    const uint64_t span = reader_->frame_index(n - 1) + 1 - reader_->frame_index(0);
    frame.index += uint64_t(lap) * span;
    frame.timestamp_us += lap * period;
    for (SensorImages& im : frame.sensors) im.timestamp_us += lap * period;
  }
  ++produced_;
  return true;
}

}  // namespace tp
