#include "tp/capture/synth.h"

#include <algorithm>
#include <cmath>

#include "tp/core/hash.h"
#include "tp/core/parallel.h"
#include "tp/core/raster.h"

namespace tp {

namespace {

constexpr float kNear = 0.05f;

float uniform(uint32_t seed, uint32_t frame, uint32_t stream, uint32_t pixel) {
  return hash_uniform(seed, frame, stream, pixel);
}
float gaussian(uint32_t seed, uint32_t frame, uint32_t stream, uint32_t pixel) {
  float u1 = uniform(seed, frame, stream * 2 + 0, pixel), u2 = uniform(seed, frame, stream * 2 + 1, pixel);
  return std::sqrt(-2.f * std::log(u1)) * std::cos(6.2831853f * u2);
}

// Tiled quad (for floor and walls) with UVs in metres / tile_m.
void add_quad(TriMesh& m, glm::vec3 origin, glm::vec3 du, glm::vec3 dv, int nu, int nv, float uv_scale) {
  const uint32_t base = uint32_t(m.positions.size());
  for (int j = 0; j <= nv; ++j)
    for (int i = 0; i <= nu; ++i) {
      m.positions.push_back(origin + du * (float(i) / nu) + dv * (float(j) / nv));
      m.uvs.push_back(glm::vec2(glm::length(du) * i / nu, glm::length(dv) * j / nv) * uv_scale);
    }
  for (int j = 0; j < nv; ++j)
    for (int i = 0; i < nu; ++i) {
      uint32_t a = base + uint32_t(j * (nu + 1) + i), b = a + 1, c = a + uint32_t(nu + 1), d = c + 1;
      m.triangles.push_back({a, b, d});
      m.triangles.push_back({a, d, c});
    }
}

std::shared_ptr<ColorImage> tile_texture(glm::vec3 a, glm::vec3 b, uint32_t seed, bool checker) {
  const int n = 256;
  auto tex = std::make_shared<ColorImage>(n, n, 3);
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) {
      bool alt = checker ? (((x / 128) + (y / 128)) & 1) : false;
      float noise = uniform(seed, 0, 99, uint32_t(y * n + x)) - 0.5f;
      glm::vec3 c = (alt ? b : a) * (1.f + 0.12f * noise);
      if (x % 128 < 2 || y % 128 < 2) c *= 0.6f;  // grout lines
      for (int k = 0; k < 3; ++k) tex->at(x, y, k) = uint8_t(std::lround(std::clamp(c[k], 0.f, 1.f) * 255.f));
    }
  return tex;
}

glm::vec3 shade(glm::vec3 albedo, glm::vec3 n) {
  const glm::vec3 key = glm::normalize(glm::vec3(0.4f, -0.5f, 0.75f));
  const glm::vec3 fill = glm::normalize(glm::vec3(-0.6f, 0.5f, 0.4f));
  float light = 0.5f + 0.4f * std::max(0.f, glm::dot(n, key)) + 0.18f * std::max(0.f, glm::dot(n, fill));
  return glm::min(albedo * light, glm::vec3(1.f));
}

// A triangle vertex in camera space plus its barycentric position in the source triangle.
struct ClipVertex {
  glm::vec3 p;
  glm::vec3 w;  // weights of the source triangle's vertices
};

// Clips a triangle against z >= kNear; returns the vertex count (0, 3 or 4).
int clip_near(const ClipVertex in[3], ClipVertex out[4]) {
  int n = 0;
  for (int i = 0; i < 3; ++i) {
    const ClipVertex& a = in[i];
    const ClipVertex& b = in[(i + 1) % 3];
    bool ain = a.p.z >= kNear, bin = b.p.z >= kNear;
    if (ain) out[n++] = a;
    if (ain != bin) {
      float t = (kNear - a.p.z) / (b.p.z - a.p.z);
      out[n++] = {a.p + (b.p - a.p) * t, a.w + (b.w - a.w) * t};
    }
  }
  return n;
}

std::vector<glm::vec2> ray_map(const CameraIntrinsics& c) {
  std::vector<glm::vec2> rays(size_t(c.width) * c.height);
  parallel_for(c.height, [&](int64_t y) {
    for (int x = 0; x < c.width; ++x)
      rays[size_t(y) * c.width + x] = undistort_normalized(c, {(x - c.cx) / c.fx, (float(y) - c.cy) / c.fy});
  });
  return rays;
}

// Z-buffer rasterization of every object into `frags`, sampling each pixel along its ray.
void rasterize_view(const SynthScene& scene, const glm::mat4& cam_from_volume, const CameraIntrinsics& cam,
                    const std::vector<glm::vec2>& rays, std::vector<Fragment>& frags) {
  frags.assign(size_t(cam.width) * cam.height, Fragment{});
  std::vector<float> zbuf(frags.size(), 1e30f);
  std::vector<glm::vec3> pc;
  const auto& objects = scene.objects();
  for (size_t o = 0; o < objects.size(); ++o) {
    const TriMesh& m = objects[o].mesh;
    pc.resize(m.positions.size());
    for (size_t i = 0; i < m.positions.size(); ++i) pc[i] = transform_point(cam_from_volume, m.positions[i]);
    for (size_t t = 0; t < m.triangles.size(); ++t) {
      const glm::uvec3 tri = m.triangles[t];
      ClipVertex in[3] = {{pc[tri.x], {1, 0, 0}}, {pc[tri.y], {0, 1, 0}}, {pc[tri.z], {0, 0, 1}}};
      if (in[0].p.z < kNear && in[1].p.z < kNear && in[2].p.z < kNear) continue;
      ClipVertex poly[4];
      int n = clip_near(in, poly);
      for (int k = 1; k + 1 < n; ++k) {
        const ClipVertex* v[3] = {&poly[0], &poly[k], &poly[k + 1]};
        glm::vec2 s[3];
        float lo_x = 1e30f, lo_y = 1e30f, hi_x = -1e30f, hi_y = -1e30f;
        for (int i = 0; i < 3; ++i) {
          s[i] = glm::vec2(v[i]->p.x / v[i]->p.z, v[i]->p.y / v[i]->p.z);
        }
        // Pixel box through the lens: vertices and edge midpoints, with a margin.
        for (int i = 0; i < 6; ++i) {
          glm::vec2 q = i < 3 ? s[i] : 0.5f * (s[i - 3] + s[(i - 2) % 3]);
          glm::vec2 d = distort_normalized(cam, q);
          float px = cam.fx * d.x + cam.cx, py = cam.fy * d.y + cam.cy;
          lo_x = std::min(lo_x, px), hi_x = std::max(hi_x, px);
          lo_y = std::min(lo_y, py), hi_y = std::max(hi_y, py);
        }
        const float margin = 2.f + 0.02f * std::max(hi_x - lo_x, hi_y - lo_y);
        if (hi_x + margin < 0 || hi_y + margin < 0 || lo_x - margin > cam.width || lo_y - margin > cam.height) continue;
        PixelBox box{std::max(0, int(lo_x - margin)), std::max(0, int(lo_y - margin)),
                     std::min(cam.width - 1, int(hi_x + margin) + 1), std::min(cam.height - 1, int(hi_y + margin) + 1)};
        const float iz0 = 1.f / v[0]->p.z, iz1 = 1.f / v[1]->p.z, iz2 = 1.f / v[2]->p.z;
        rasterize_triangle(
            s[0], s[1], s[2], box, [&](int x, int y) { return rays[size_t(y) * cam.width + x]; },
            [&](int x, int y, float l0, float l1, float l2) {
              const float iz = l0 * iz0 + l1 * iz1 + l2 * iz2;
              const float z = 1.f / iz;
              const size_t idx = size_t(y) * cam.width + x;
              if (z >= zbuf[idx]) return;
              zbuf[idx] = z;
              // Perspective-correct weights of the clipped vertices, then of the source triangle.
              const float a0 = l0 * iz0 * z, a1 = l1 * iz1 * z, a2 = l2 * iz2 * z;
              const glm::vec3 w = a0 * v[0]->w + a1 * v[1]->w + a2 * v[2]->w;
              frags[idx] = {int32_t(o), int32_t(t), glm::vec2(w.y, w.z), z};
            });
      }
    }
  }
}

}  // namespace

SynthScene::SynthScene(std::unique_ptr<Subject> subject, bool background, uint32_t seed)
    : subject_(std::move(subject)) {
  objects_.resize(1);
  if (background) {
    TexturedMesh floor, walls;
    add_quad(floor.mesh, {-4, -4, 0}, {8, 0, 0}, {0, 8, 0}, 16, 16, 0.5f);
    floor.texture = tile_texture({0.55f, 0.52f, 0.48f}, {0.38f, 0.36f, 0.33f}, seed + 11, true);
    const float w = 3.2f, h = 3.0f;
    add_quad(walls.mesh, {-w, w, 0}, {2 * w, 0, 0}, {0, 0, h}, 12, 6, 0.4f);   // +y wall, facing -y
    add_quad(walls.mesh, {w, -w, 0}, {-2 * w, 0, 0}, {0, 0, h}, 12, 6, 0.4f);  // -y wall
    add_quad(walls.mesh, {w, w, 0}, {0, -2 * w, 0}, {0, 0, h}, 12, 6, 0.4f);   // +x wall
    add_quad(walls.mesh, {-w, -w, 0}, {0, 2 * w, 0}, {0, 0, h}, 12, 6, 0.4f);  // -x wall
    walls.texture = tile_texture({0.78f, 0.74f, 0.66f}, {0.78f, 0.74f, 0.66f}, seed + 12, false);
    floor.mesh.compute_normals();
    walls.mesh.compute_normals();
    objects_.push_back(std::move(floor));
    objects_.push_back(std::move(walls));
  }
  set_time(0.0);
}

void SynthScene::set_time(double t) { subject_->pose(t, objects_[0]); }

glm::vec3 SynthScene::surface_point(int object, int triangle, glm::vec2 bary) const {
  const TriMesh& m = objects_[size_t(object)].mesh;
  const glm::uvec3 t = m.triangles[size_t(triangle)];
  return (1.f - bary.x - bary.y) * m.positions[t.x] + bary.x * m.positions[t.y] + bary.y * m.positions[t.z];
}

glm::vec3 SynthScene::surface_color(int object, int triangle, glm::vec2 bary) const {
  const TexturedMesh& obj = objects_[size_t(object)];
  const TriMesh& m = obj.mesh;
  const glm::uvec3 t = m.triangles[size_t(triangle)];
  const float b0 = 1.f - bary.x - bary.y;
  glm::vec2 uv = b0 * m.uvs[t.x] + bary.x * m.uvs[t.y] + bary.y * m.uvs[t.z];
  glm::vec3 n = glm::normalize(b0 * m.normals[t.x] + bary.x * m.normals[t.y] + bary.y * m.normals[t.z]);
  glm::vec3 albedo = obj.texture ? sample_texture(*obj.texture, uv) : glm::vec3(0.7f);
  return shade(albedo, n);
}

SensorRenderer::SensorRenderer(const SensorModel& sensor)
    : sensor_(sensor), depth_rays_(ray_map(sensor.depth)), color_rays_(ray_map(sensor.color)) {}

void SensorRenderer::render(const SynthScene& scene, const SynthOptions& o, uint64_t frame, uint32_t s,
                            SensorImages& out) {
  const CameraIntrinsics& dc = sensor_.depth;
  const CameraIntrinsics& cc = sensor_.color;
  const glm::mat4 depth_from_volume = sensor_.depth_from_volume();
  rasterize_view(scene, depth_from_volume, dc, depth_rays_, depth_frags_);
  rasterize_view(scene, sensor_.color_from_volume(), cc, color_rays_, color_frags_);
  const uint32_t f32 = uint32_t(frame);

  // Depth: noise, then missing pixels at grazing angles, depth edges and at random.
  const DepthNoiseOptions& dn = o.depth_noise;
  out.depth.resize(dc.width, dc.height, 1);
  const glm::vec3 eye = sensor_.position_in_volume();
  const float cos_start = std::cos(glm::radians(dn.grazing_start_deg));
  const float cos_end = std::cos(glm::radians(dn.grazing_end_deg));
  for (int y = 0; y < dc.height; ++y)
    for (int x = 0; x < dc.width; ++x) {
      const size_t i = size_t(y) * dc.width + x;
      const Fragment& f = depth_frags_[i];
      uint16_t mm = 0;
      if (f.object >= 0 && f.z >= sensor_.min_depth_m && f.z <= sensor_.max_depth_m) {
        float z = f.z;
        if (dn.enabled) {
          const TriMesh& m = scene.objects()[size_t(f.object)].mesh;
          const glm::uvec3 t = m.triangles[size_t(f.triangle)];
          glm::vec3 n = glm::normalize(glm::cross(m.positions[t.y] - m.positions[t.x], m.positions[t.z] - m.positions[t.x]));
          glm::vec3 p = scene.surface_point(f.object, f.triangle, f.bary);
          float cos_theta = std::abs(glm::dot(n, glm::normalize(eye - p)));
          bool drop = false;
          if (cos_theta < cos_start) {
            float a = (cos_start - cos_theta) / std::max(1e-6f, cos_start - cos_end);
            drop = uniform(o.seed, f32, s * 16 + 1, uint32_t(i)) < a;
          }
          if (!drop && uniform(o.seed, f32, s * 16 + 2, uint32_t(i)) < dn.random_drop_probability) drop = true;
          if (!drop && dn.edge_drop_probability > 0) {
            const int nx[4] = {-1, 1, 0, 0}, ny[4] = {0, 0, -1, 1};
            bool edge = false;
            for (int k = 0; k < 4 && !edge; ++k) {
              int xx = x + nx[k], yy = y + ny[k];
              if (xx < 0 || yy < 0 || xx >= dc.width || yy >= dc.height) continue;
              const Fragment& g = depth_frags_[size_t(yy) * dc.width + xx];
              edge = g.object < 0 || std::abs(g.z - f.z) > dn.edge_jump_m;
            }
            if (edge && uniform(o.seed, f32, s * 16 + 3, uint32_t(i)) < dn.edge_drop_probability) drop = true;
          }
          if (!drop) {
            const float theta = std::acos(std::min(1.f, cos_theta));
            const float g = std::min(theta, 1.5f);
            const float sigma = 0.0012f + 0.0019f * (z - 0.4f) * (z - 0.4f) +
                                0.0001f / std::sqrt(z) * g * g / ((1.5707963f - g) * (1.5707963f - g));
            z += std::min(sigma, 0.05f) * gaussian(o.seed, f32, s * 16 + 4, uint32_t(i));
          } else {
            z = 0.f;
          }
        }
        mm = uint16_t(std::clamp(std::lround(z * 1000.f), 0l, 65535l));
      }
      out.depth.data[i] = mm;
    }

  // Colour: shaded albedo, sensor noise; an unlit grey where the ray hits nothing.
  out.color.resize(cc.width, cc.height, 3);
  for (int y = 0; y < cc.height; ++y)
    for (int x = 0; x < cc.width; ++x) {
      const size_t i = size_t(y) * cc.width + x;
      const Fragment& f = color_frags_[i];
      glm::vec3 c = f.object >= 0 ? scene.surface_color(f.object, f.triangle, f.bary) : glm::vec3(0.3f);
      for (int k = 0; k < 3; ++k) {
        float v = c[k] * 255.f;
        if (o.color_noise_sigma > 0) v += o.color_noise_sigma * gaussian(o.seed, f32, s * 16 + 5 + k, uint32_t(i));
        out.color.data[i * 3 + k] = uint8_t(std::clamp(std::lround(v), 0l, 255l));
      }
    }
}

Result<std::unique_ptr<SynthSource>> SynthSource::create(const SynthOptions& options) {
  if (options.rig.sensors < 1 || options.rig.sensors > 16) return Status::error("--sensors must be 1..16");
  std::unique_ptr<Subject> subject;
  if (options.mesh_path.empty()) {
    if (!(options.figure.height_m >= 1.0f && options.figure.height_m <= 2.5f))
      return Status::error("figure height must be 1.0..2.5 m");
    subject = make_procedural_figure(options.figure);
  } else {
    auto s = load_mesh_subject(options.mesh_path, options.mesh);
    if (!s) return s.status();
    subject = std::move(*s);
  }
  return create(options, std::move(subject), SensorRig{});
}

Result<std::unique_ptr<SynthSource>> SynthSource::create(const SynthOptions& options, std::unique_ptr<Subject> subject,
                                                         const SensorRig& rig) {
  if (!(options.frame_rate_hz > 0 && options.frame_rate_hz <= 1000)) return Status::error("frame rate must be in (0, 1000] Hz");
  if (!subject) return Status::error("no subject");
  std::unique_ptr<SynthSource> src(new SynthSource);
  src->options_ = options;
  src->rig_ = rig.sensors.empty() ? make_ring_rig(options.rig) : rig;
  TP_RETURN_IF_ERROR(validate_rig(src->rig_));
  src->scene_ = std::make_unique<SynthScene>(std::move(subject), options.background, options.seed);
  for (const SensorModel& s : src->rig_.sensors) src->renderers_.push_back(std::make_unique<SensorRenderer>(s));
  return src;
}

Status SynthSource::render(uint64_t index, CaptureFrame& frame) {
  const double t = double(index) / options_.frame_rate_hz;
  scene_->set_time(t);
  frame.index = index;
  frame.timestamp_us = int64_t(std::llround(t * 1e6));
  frame.sensors.resize(rig_.sensors.size());
  parallel_for(int64_t(rig_.sensors.size()), [&](int64_t s) {
    renderers_[size_t(s)]->render(*scene_, options_, index, uint32_t(s), frame.sensors[size_t(s)]);
    frame.sensors[size_t(s)].timestamp_us = frame.timestamp_us + s * options_.sensor_sync_offset_us;
  });
  return Status::ok_status();
}

Result<bool> SynthSource::next(CaptureFrame& frame) {
  if (options_.frames >= 0 && int64_t(next_index_) >= options_.frames) return false;
  TP_RETURN_IF_ERROR(render(next_index_, frame));
  ++next_index_;
  return true;
}

}  // namespace tp
