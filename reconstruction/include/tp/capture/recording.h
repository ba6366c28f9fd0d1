// The on-disk RGBD sequence format (docs/formats.md, "Recording folder"): rig.json, an index
// capture.json with per-frame and per-sensor time stamps, and per sensor 16-bit depth PNGs
// (millimetres) and colour JPEGs or PNGs. A writer, a random-access reader, and a source that
// plays a recording back at its recorded rate or as fast as possible.
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "tp/capture/frame.h"

namespace tp {

enum class ColorFileFormat { kJpeg, kPng };

// One frame of the index (capture.json).
struct RecordingIndexEntry {
  uint64_t index;
  int64_t timestamp_us;
  std::vector<int64_t> sensor_timestamps_us;
};

struct RecordingWriterOptions {
  ColorFileFormat color_format = ColorFileFormat::kJpeg;
  int jpeg_quality = 95;
  double frame_rate_hz = 30.0;
};

class RecordingWriter {
 public:
  // Creates the folder, writes rig.json; fails when the rig is invalid.
  static Result<std::unique_ptr<RecordingWriter>> create(const std::string& dir, const SensorRig& rig,
                                                         const RecordingWriterOptions& options = {});
  // Writes one frame's images (sensors in parallel) and appends it to the index.
  Status write(const CaptureFrame& frame);
  // Writes capture.json; also called by the destructor if not called before.
  Status finish();
  ~RecordingWriter();

 private:
  RecordingWriter() = default;
  using IndexEntry = RecordingIndexEntry;
  std::string dir_;
  SensorRig rig_;
  RecordingWriterOptions options_;
  std::vector<IndexEntry> entries_;
  bool finished_ = false;
};

class RecordingReader {
 public:
  static Result<std::unique_ptr<RecordingReader>> open(const std::string& dir);
  const SensorRig& rig() const { return rig_; }
  double frame_rate_hz() const { return frame_rate_hz_; }
  int64_t frame_count() const { return int64_t(entries_.size()); }
  uint64_t frame_index(int64_t i) const { return entries_[size_t(i)].index; }
  // Reads frame i (0-based position in the index), decoding sensors in parallel; checks sizes.
  Result<CaptureFrame> read(int64_t i) const;
  // The same into `frame`, reusing its image buffers where the sizes repeat (a playback loop
  // that recycles its frames then allocates nothing); on an error `frame` is unspecified.
  Status read_into(int64_t i, CaptureFrame& frame) const;

 private:
  using IndexEntry = RecordingIndexEntry;
  std::string dir_;
  SensorRig rig_;
  double frame_rate_hz_ = 30.0;
  std::string color_ext_;
  std::vector<IndexEntry> entries_;
};

struct PlaybackOptions {
  bool realtime = true;     // pace frames at the recorded rate; false = as fast as possible
  double rate_hz = 0.0;     // 0 = the recording's rate
  bool loop = false;        // start over at the end (time stamps keep increasing)
};

class PlaybackSource : public CaptureSource {
 public:
  PlaybackSource(std::unique_ptr<RecordingReader> reader, PlaybackOptions options = {});
  const SensorRig& rig() const override { return reader_->rig(); }
  double frame_rate_hz() const override { return rate_hz_; }
  int64_t frame_count() const override { return options_.loop ? -1 : reader_->frame_count(); }
  Result<bool> next(CaptureFrame& frame) override;

 private:
  std::unique_ptr<RecordingReader> reader_;
  PlaybackOptions options_;
  double rate_hz_;
  int64_t produced_ = 0;
  std::chrono::steady_clock::time_point start_;
};

// Paths inside a recording folder (one place for the layout).
std::string recording_depth_path(const std::string& dir, size_t sensor, uint64_t index);
std::string recording_color_path(const std::string& dir, size_t sensor, uint64_t index, const std::string& ext);

}  // namespace tp
