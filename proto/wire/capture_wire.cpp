#include "capture_wire.h"

#include <cmath>
#include <cstring>

#include "tp/core/file_io.h"
#include "tp/core/image_codec.h"

namespace tp::wire {

void to_proto(const glm::mat4& m, v1::Mat4* out) {
  out->clear_m();
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) out->add_m(m[c][r]);
}

Status from_proto(const v1::Mat4& m, glm::mat4& out, const char* what) {
  if (m.m_size() != 16) return Status::error(std::string(what) + ": a matrix needs 16 values, got " + std::to_string(m.m_size()));
  for (int i = 0; i < 16; ++i) {
    if (!std::isfinite(m.m(i))) return Status::error(std::string(what) + ": matrix has a non-finite value");
    out[i / 4][i % 4] = m.m(i);
  }
  return Status::ok_status();
}

void to_proto(const Box3& b, v1::Box3* out) {
  out->mutable_min()->set_x(b.min.x), out->mutable_min()->set_y(b.min.y), out->mutable_min()->set_z(b.min.z);
  out->mutable_max()->set_x(b.max.x), out->mutable_max()->set_y(b.max.y), out->mutable_max()->set_z(b.max.z);
}

Status from_proto(const v1::Box3& b, Box3& out, const char* what) {
  out.min = {b.min().x(), b.min().y(), b.min().z()};
  out.max = {b.max().x(), b.max().y(), b.max().z()};
  for (int i = 0; i < 3; ++i)
    if (!std::isfinite(out.min[i]) || !std::isfinite(out.max[i]) || !(out.min[i] < out.max[i]))
      return Status::error(std::string(what) + ": box needs finite min < max on every axis");
  return Status::ok_status();
}

namespace {

void intrinsics_to_proto(const CameraIntrinsics& c, v1::Intrinsics* out) {
  out->set_width(uint32_t(c.width));
  out->set_height(uint32_t(c.height));
  out->set_fx(c.fx), out->set_fy(c.fy), out->set_cx(c.cx), out->set_cy(c.cy);
  for (float k : c.k) out->add_distortion(k);
}

Status intrinsics_from_proto(const v1::Intrinsics& in, CameraIntrinsics& c, const std::string& what) {
  if (in.width() == 0 || in.height() == 0 || in.width() > 16384 || in.height() > 16384)
    return Status::error(what + ": image size must be 1..16384");
  if (in.distortion_size() > 8) return Status::error(what + ": at most 8 distortion coefficients");
  c.width = int(in.width()), c.height = int(in.height());
  c.fx = float(in.fx()), c.fy = float(in.fy()), c.cx = float(in.cx()), c.cy = float(in.cy());
  for (float& k : c.k) k = 0;
  for (int i = 0; i < in.distortion_size(); ++i) c.k[i] = float(in.distortion(i));
  finalize_intrinsics(c);
  return Status::ok_status();
}

}  // namespace

void to_proto(const SensorRig& rig, v1::SensorRig* out) {
  out->Clear();
  to_proto(rig.volume, out->mutable_volume());
  for (const SensorModel& s : rig.sensors) {
    v1::SensorModel* m = out->add_sensors();
    m->set_name(s.name);
    m->set_serial(s.serial);
    intrinsics_to_proto(s.depth, m->mutable_depth());
    intrinsics_to_proto(s.color, m->mutable_color());
    to_proto(s.color_from_depth, m->mutable_color_from_depth());
    to_proto(s.volume_from_depth, m->mutable_volume_from_depth());
    m->set_min_depth_m(s.min_depth_m);
    m->set_max_depth_m(s.max_depth_m);
  }
}

Result<SensorRig> from_proto(const v1::SensorRig& in) {
  SensorRig rig;
  TP_RETURN_IF_ERROR(from_proto(in.volume(), rig.volume, "rig.volume"));
  if (in.sensors_size() == 0 || in.sensors_size() > 64) return Status::error("rig needs 1..64 sensors");
  for (int i = 0; i < in.sensors_size(); ++i) {
    const v1::SensorModel& m = in.sensors(i);
    std::string what = "rig.sensors[" + std::to_string(i) + "]";
    SensorModel s;
    s.name = m.name().substr(0, 256);
    s.serial = m.serial().substr(0, 256);
    TP_RETURN_IF_ERROR(intrinsics_from_proto(m.depth(), s.depth, what + ".depth"));
    TP_RETURN_IF_ERROR(intrinsics_from_proto(m.color(), s.color, what + ".color"));
    TP_RETURN_IF_ERROR(from_proto(m.color_from_depth(), s.color_from_depth, "color_from_depth"));
    TP_RETURN_IF_ERROR(from_proto(m.volume_from_depth(), s.volume_from_depth, "volume_from_depth"));
    s.min_depth_m = m.min_depth_m();
    s.max_depth_m = m.max_depth_m();
    rig.sensors.push_back(std::move(s));
  }
  TP_RETURN_IF_ERROR(validate_rig(rig));
  return rig;
}

Status encode_sensor_frame(const SensorImages& im, uint64_t frame_index, uint32_t sensor,
                           const SensorFrameEncoding& enc, v1::SensorFrame* out) {
  out->Clear();
  out->set_frame_index(frame_index);
  out->set_sensor(sensor);
  out->set_timestamp_us(im.timestamp_us);
  v1::DepthImage* d = out->mutable_depth();
  d->set_width(uint32_t(im.depth.width));
  d->set_height(uint32_t(im.depth.height));
  d->set_encoding(enc.depth);
  const size_t raw_depth = im.depth.data.size() * 2;
  switch (enc.depth) {
    case v1::DEPTH_RAW_U16_LE:
      d->set_data(im.depth.data.data(), raw_depth);
      break;
    case v1::DEPTH_ZSTD_U16_LE: {
      Bytes z = zstd_compress(im.depth.data.data(), raw_depth, enc.zstd_level);
      d->set_data(z.data(), z.size());
      break;
    }
    case v1::DEPTH_PNG16: {
      auto png = encode_png16(im.depth);
      if (!png) return png.status();
      d->set_data(png->data(), png->size());
      break;
    }
    default:
      return Status::error("unsupported depth encoding");
  }
  v1::ColorImage* c = out->mutable_color();
  c->set_width(uint32_t(im.color.width));
  c->set_height(uint32_t(im.color.height));
  c->set_encoding(enc.color);
  if (enc.color == v1::COLOR_RAW_RGB8) {
    c->set_data(im.color.data.data(), im.color.data.size());
  } else if (enc.color == v1::COLOR_JPEG) {
    auto jpg = encode_jpeg(im.color, enc.jpeg_quality);
    if (!jpg) return jpg.status();
    c->set_data(jpg->data(), jpg->size());
  } else {
    return Status::error("unsupported colour encoding");
  }
  return Status::ok_status();
}

Status decode_sensor_frame(const v1::SensorFrame& msg, const SensorModel& sensor, SensorImages& out) {
  const v1::DepthImage& d = msg.depth();
  const v1::ColorImage& c = msg.color();
  if (int(d.width()) != sensor.depth.width || int(d.height()) != sensor.depth.height)
    return Status::error("depth is " + std::to_string(d.width()) + "x" + std::to_string(d.height()) + ", calibrated " +
                         std::to_string(sensor.depth.width) + "x" + std::to_string(sensor.depth.height));
  if (int(c.width()) != sensor.color.width || int(c.height()) != sensor.color.height)
    return Status::error("color is " + std::to_string(c.width()) + "x" + std::to_string(c.height()) + ", calibrated " +
                         std::to_string(sensor.color.width) + "x" + std::to_string(sensor.color.height));
  out.timestamp_us = msg.timestamp_us();
  const size_t raw_depth = size_t(d.width()) * d.height() * 2;
  out.depth.resize(int(d.width()), int(d.height()), 1);
  const auto* dp = reinterpret_cast<const uint8_t*>(d.data().data());
  switch (d.encoding()) {
    case v1::DEPTH_RAW_U16_LE:
      if (d.data().size() != raw_depth) return Status::error("raw depth has " + std::to_string(d.data().size()) + " bytes, expected " + std::to_string(raw_depth));
      std::memcpy(out.depth.data.data(), dp, raw_depth);
      break;
    case v1::DEPTH_ZSTD_U16_LE:
      TP_RETURN_IF_ERROR(zstd_decompress_into(dp, d.data().size(), out.depth.data.data(), raw_depth).with_context("depth"));
      break;
    case v1::DEPTH_PNG16:
      // (into the frame's own buffers, as the colour below: a recycled frame allocates nothing)
      TP_RETURN_IF_ERROR(decode_png16_into(dp, d.data().size(), out.depth).with_context("depth"));
      if (out.depth.width != int(d.width()) || out.depth.height != int(d.height())) return Status::error("depth PNG size differs from its header");
      break;
    default:
      return Status::error("unknown depth encoding " + std::to_string(int(d.encoding())));
  }
  const auto* cp = reinterpret_cast<const uint8_t*>(c.data().data());
  if (c.encoding() == v1::COLOR_RAW_RGB8) {
    const size_t raw = size_t(c.width()) * c.height() * 3;
    if (c.data().size() != raw) return Status::error("raw color has " + std::to_string(c.data().size()) + " bytes, expected " + std::to_string(raw));
    out.color.resize(int(c.width()), int(c.height()), 3);
    std::memcpy(out.color.data.data(), cp, raw);
  } else if (c.encoding() == v1::COLOR_JPEG) {
    TP_RETURN_IF_ERROR(decode_jpeg_into(cp, c.data().size(), out.color, int(c.width()), int(c.height())).with_context("color"));
  } else {
    return Status::error("unknown color encoding " + std::to_string(int(c.encoding())));
  }
  return Status::ok_status();
}

}  // namespace tp::wire
