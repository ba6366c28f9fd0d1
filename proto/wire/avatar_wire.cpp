#include "wire/avatar_wire.h"

#include <cmath>

namespace tp::wire {

namespace {

void put_vec3(glm::vec3 v, v1::Vec3* out) {
  out->set_x(v.x);
  out->set_y(v.y);
  out->set_z(v.z);
}

constexpr uint32_t kMaxTextureSide = 16384;

}  // namespace

void to_proto(const EncodedAvatar& e, v1::AvatarFrame* out) {
  put_vec3(e.quantization_box.min, out->mutable_quantization_box()->mutable_min());
  put_vec3(e.quantization_box.max, out->mutable_quantization_box()->mutable_max());
  v1::GeometryPayload* g = out->mutable_geometry();
  g->set_encoding(e.grid_geometry ? v1::GEOMETRY_GRID_MC_ZSTD : v1::GEOMETRY_Q16_INDEXED_ZSTD);
  g->set_vertex_count(e.vertex_count);
  g->set_triangle_count(e.triangle_count);
  g->set_data(e.geometry.data(), e.geometry.size());
  out->set_geometry_bytes(uint32_t(e.geometry.size()));
  out->clear_textures();
  uint64_t texture_bytes = 0;
  for (const EncodedTexture& t : e.textures) {
    v1::SensorTexture* st = out->add_textures();
    st->set_sensor(uint32_t(t.sensor));
    st->set_first_triangle(t.first_triangle);
    st->set_triangle_count(t.triangle_count);
    st->set_image_width(uint32_t(t.width));
    st->set_image_height(uint32_t(t.height));
    st->mutable_box()->set_x(uint32_t(t.box.x0));
    st->mutable_box()->set_y(uint32_t(t.box.y0));
    st->mutable_box()->set_width(uint32_t(t.box.width()));
    st->mutable_box()->set_height(uint32_t(t.box.height()));
    st->set_encoding(v1::COLOR_JPEG);
    st->set_data(t.jpeg.data(), t.jpeg.size());
    st->set_tile_size(uint32_t(t.tile));
    st->set_tile_mask(t.tile_mask.data(), t.tile_mask.size());
    texture_bytes += t.jpeg.size() + t.tile_mask.size();
  }
  out->set_texture_bytes(uint32_t(texture_bytes));
  out->set_texture_scale(uint32_t(e.texture_scale));
}

Result<EncodedAvatar> from_proto(const v1::AvatarFrame& f) {
  EncodedAvatar e;
  const v1::GeometryPayload& g = f.geometry();
  if (g.encoding() != v1::GEOMETRY_Q16_INDEXED_ZSTD && g.encoding() != v1::GEOMETRY_GRID_MC_ZSTD)
    return Status::error("avatar frame: unsupported geometry encoding");
  e.grid_geometry = g.encoding() == v1::GEOMETRY_GRID_MC_ZSTD;
  if (e.grid_geometry != is_grid_geometry(reinterpret_cast<const uint8_t*>(g.data().data()), g.data().size()))
    return Status::error("avatar frame: the geometry payload is not of its encoding");
  e.vertex_count = g.vertex_count();
  e.triangle_count = g.triangle_count();
  e.geometry.assign(g.data().begin(), g.data().end());
  const v1::Box3& b = f.quantization_box();
  e.quantization_box.min = glm::vec3(b.min().x(), b.min().y(), b.min().z());
  e.quantization_box.max = glm::vec3(b.max().x(), b.max().y(), b.max().z());
  for (int k = 0; k < 3; ++k)
    if (!std::isfinite(e.quantization_box.min[k]) || !std::isfinite(e.quantization_box.max[k]))
      return Status::error("avatar frame: non-finite quantization box");
  if (f.texture_scale() < 1 || f.texture_scale() > 64) return Status::error("avatar frame: texture scale out of range");
  e.texture_scale = int(f.texture_scale());
  for (const v1::SensorTexture& st : f.textures()) {
    if (st.encoding() != v1::COLOR_JPEG) return Status::error("avatar frame: texture encoding must be JPEG");
    if (st.sensor() > 255 || st.image_width() < 1 || st.image_height() < 1 || st.image_width() > kMaxTextureSide ||
        st.image_height() > kMaxTextureSide)
      return Status::error("avatar frame: texture sensor or size out of range");
    const v1::Rect& r = st.box();
    if (uint64_t(r.x()) + r.width() > st.image_width() || uint64_t(r.y()) + r.height() > st.image_height())
      return Status::error("avatar frame: texture box outside its image");
    EncodedTexture t;
    t.sensor = int(st.sensor());
    t.width = int(st.image_width());
    t.height = int(st.image_height());
    t.box = {int(r.x()), int(r.y()), int(r.x() + r.width()), int(r.y() + r.height())};
    if (t.box.empty()) t.box = {};
    t.first_triangle = st.first_triangle();
    t.triangle_count = st.triangle_count();
    t.jpeg.assign(st.data().begin(), st.data().end());
    if (st.tile_size() > 16) return Status::error("avatar frame: texture tile size out of range");
    t.tile = int(st.tile_size());
    t.tile_mask.assign(st.tile_mask().begin(), st.tile_mask().end());
    e.textures.push_back(std::move(t));
  }
  return e;
}

}  // namespace tp::wire
