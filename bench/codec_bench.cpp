// codec_bench: pre-blended texture generation and the avatar codec per frame, for the synthetic
// default capture in each mode (viewer in front of the avatar at 2 m; mode IV also at 10 m,
// minified): texture ms, encode and decode ms, bytes of geometry and texture, bits per
// triangle, Mbit/s at 60 Hz, against the raw representation (unindexed float positions,
// uncompressed texels of the same boxes). With --mesh FILE (PLY, OBJ, glTF... through assimp)
// it measures the geometry codec on that mesh.
//   codec_bench [--frames 4] [--repeats 5] [--zstd 1] [--jpeg 90] [--mesh FILE]
#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <glm/gtc/matrix_transform.hpp>
#include <string>
#include <vector>

#include "bench_views.h"
#include "cli.h"
#include "tp/core/memory.h"
#include "tp/capture/subject.h"
#include "tp/capture/synth.h"
#include "tp/codec/avatar_codec.h"
#include "tp/core/timing.h"
#include "tp/recon/eye_views.h"

using namespace tp;

namespace {

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

int bench_mesh(const std::string& path, int repeats, int zstd_level) {
  MeshSubjectOptions mo;
  mo.animate = false;
  auto subject = load_mesh_subject(path, mo);
  if (!subject) {
    std::fprintf(stderr, "codec_bench: %s\n", subject.error().c_str());
    return 2;
  }
  TexturedMesh tm;
  (*subject)->pose(0, tm);
  AvatarGeometry g;
  g.positions = tm.mesh.positions;
  g.triangles = tm.mesh.triangles;
  canonicalize_vertices(g);
  std::vector<double> enc, dec;
  size_t bytes = 0;
  for (int r = 0; r < repeats + 1; ++r) {
    auto t = Clock::now();
    auto b = encode_geometry(g.positions, g.triangles, zstd_level);
    const double e = ms_since(t);
    if (!b) {
      std::fprintf(stderr, "codec_bench: %s\n", b.error().c_str());
      return 1;
    }
    std::vector<glm::vec3> pos;
    std::vector<glm::uvec3> tris;
    t = Clock::now();
    Status s = decode_geometry(b->data(), b->size(), pos, tris);
    const double d = ms_since(t);
    if (!s.ok()) {
      std::fprintf(stderr, "codec_bench: %s\n", s.message().c_str());
      return 1;
    }
    bytes = b->size();
    if (r > 0) enc.push_back(e), dec.push_back(d);
  }
  const double nt = double(g.triangles.size());
  std::printf("mesh %s: %zu triangles, %zu vertices\n", path.c_str(), g.triangles.size(), g.positions.size());
  std::printf("%-28s %10s %10s %9s %9s\n", "encoding", "bytes", "bits/tri", "enc ms", "dec ms");
  std::printf("%-28s %10zu %10.1f %9s %9s\n", "raw unindexed float", size_t(nt * 36), 288.0, "-", "-");
  std::printf("%-28s %10zu %10.1f %9s %9s\n", "unindexed 16-bit (paper)", size_t(nt * 18), 144.0, "-", "-");
  std::printf("%-28s %10zu %10.1f %9.2f %9.2f\n", "tp q16 indexed zstd", bytes, 8.0 * double(bytes) / nt, median(enc), median(dec));
  return 0;
}

// The rows: modes I-IV with the viewer at 2 m, and mode IV minified (10 m: texture level
// below 1, so the colour is downsampled for each new capture).
struct Row {
  const char* name;
  ReconstructionMode mode;
  ViewFeedback feedback;
};
std::vector<Row> rows() {
  std::vector<Row> r;
  const char* names[] = {"I", "II", "III", "IV"};
  for (int m = 1; m <= 4; ++m) r.push_back({names[m - 1], ReconstructionMode(m), bench::viewer_at_2m(ReconstructionMode(m))});
  r.push_back({"IV 10 m", ReconstructionMode::kIV, bench::stereo_viewer({0, -10, 1.6f}, {0, 0, 1.f}, ReconstructionMode::kIV)});
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  tp::tune_allocator_for_frames();
  cli::Args a(argc, argv, 1, {});
  if (!a.check_known({"frames", "repeats", "zstd", "jpeg", "mesh"})) {
    std::fprintf(stderr, "codec_bench: %s\n", a.error().c_str());
    return 2;
  }
  const int frames = int(a.integer("frames", 4)), repeats = int(a.integer("repeats", 5));
  CodecParams cp;
  cp.zstd_level = int(a.integer("zstd", CodecParams().zstd_level));
  cp.jpeg_quality = int(a.integer("jpeg", 90));
  if (!a.ok() || frames < 1 || repeats < 1 || cp.jpeg_quality < 1 || cp.jpeg_quality > 100) {
    std::fprintf(stderr, "codec_bench: %s\n", a.ok() ? "bad --frames, --repeats or --jpeg" : a.error().c_str());
    return 2;
  }
  if (a.has("mesh")) return bench_mesh(a.get("mesh"), repeats, cp.zstd_level);

  auto src = SynthSource::create(SynthOptions());
  if (!src) return 2;
  const SensorRig rig = (*src)->rig();
  std::vector<CaptureFrame> capture(static_cast<size_t>(frames));
  cli::Progress progress("rendering the synthetic capture", frames);
  for (int i = 0; i < frames; ++i) {
    (void)(*src)->render(uint64_t(i * 9), capture[size_t(i)]);
    progress.update(i + 1);
  }
  progress.finish();
  auto cal = std::make_shared<CalibrationSet>(build_calibration(rig));
  std::printf("codec_bench: synthetic default capture, %d frames x %d repeats, one thread; zstd %d, JPEG %d (4:4:4)\n", frames,
              repeats, cp.zstd_level, cp.jpeg_quality);
  std::printf("times in ms (medians); bytes per frame (medians); Mbit/s at 60 Hz\n\n");
  std::printf("%-7s %7s %7s | %7s %7s %7s %7s %7s | %9s %9s %8s %8s | %8s | %9s %8s\n", "mode", "tris", "texels", "texture", "enc geo",
              "enc tex", "dec geo", "dec tex", "geo B", "tex B", "bits/tri", "Mbit/s", "mesh b/t", "raw B", "raw Mb/s");
  const std::vector<Row> table = rows();
  struct {
    double bits = 0, enc_geo = 0, dec_geo = 0, texture_and_encode = 0, tris = 0;
  } mode1;
  std::vector<std::array<double, 4>> phases(table.size());  // per row: texture generation's parts (TexturedAvatar::Phases)
  for (size_t m = 0; m < table.size(); ++m) {
    ReconstructionParams rp;
    rp.reuse_images = false;
    Reconstructor rec(rig, cal, rp);
    TextureBuilder tb(rig, cal);
    std::vector<double> st[5], gb, tbytes, rawb, tris, texels, ph[4], meshb;
    size_t grid_frames = 0, all_frames = 0;
    // Reused from frame to frame, as a site server and a client do.
    TexturedAvatar ta;
    EncodedAvatar ea;
    DecodedAvatar da;
    for (int r = 0; r < repeats + 1; ++r)
      for (const CaptureFrame& frame : capture) {
        AvatarGeometry g;
        FrameStats fs;
        if (!rec.run(frame, table[m].feedback, glm::mat4(1.f), {}, g, fs).ok()) return 1;
        std::vector<const SensorMaps*> maps;
        for (size_t s = 0; s < rig.sensors.size(); ++s) maps.push_back(&rec.sensor_maps(s));
        Status ok = tb.build(g, frame, maps, ta);
        if (ok.ok()) ok = encode_avatar(ta, cp, ea);
        if (ok.ok()) ok = decode_avatar(ea, *cal, da);
        if (!ok.ok()) {
          std::fprintf(stderr, "codec_bench: %s\n", ok.message().c_str());
          return 1;
        }
        if (r == 0) continue;
        // The mesh payload (TPG2) of the same geometry, for comparison (its vertices by first use).
        AvatarGeometry canon = ta.geometry;
        canonicalize_vertices(canon);
        auto mesh = encode_geometry(canon.positions, canon.triangles, cp.zstd_level);
        if (mesh) meshb.push_back(double(mesh->size()));
        grid_frames += ea.grid_geometry;
        ++all_frames;
        st[0].push_back(ta.ms);
        ph[0].push_back(ta.phases.weigh), ph[1].push_back(ta.phases.texels), ph[2].push_back(ta.phases.group), ph[3].push_back(ta.phases.raster);
        st[1].push_back(ea.geometry_ms);
        st[2].push_back(ea.texture_ms);
        st[3].push_back(da.geometry_ms);
        st[4].push_back(da.texture_ms);
        gb.push_back(double(ea.geometry.size()));
        tbytes.push_back(double(ea.texture_bytes()));
        double box_texels = 0;
        for (const EncodedTexture& t : ea.textures) box_texels += double(t.box.width()) * t.box.height();
        rawb.push_back(36.0 * double(ea.triangle_count) + 3.0 * box_texels);
        tris.push_back(double(ea.triangle_count));
        texels.push_back(double(ta.texels_written));
      }
    const double total = median(gb) + median(tbytes);
    std::printf("%-7s %7.0f %7.0f | %7.2f %7.2f %7.2f %7.2f %7.2f | %9.0f %9.0f %8.1f %8.1f | %8.1f | %9.0f %8.1f%s\n", table[m].name,
                median(tris), median(texels), median(st[0]), median(st[1]), median(st[2]), median(st[3]), median(st[4]), median(gb),
                median(tbytes), 8.0 * median(gb) / std::max(1.0, median(tris)), total * 8.0 * 60.0 / 1e6,
                8.0 * median(meshb) / std::max(1.0, median(tris)), median(rawb), median(rawb) * 8.0 * 60.0 / 1e6,
                grid_frames == all_frames ? "" : "  (some frames sent the mesh)");
    std::fflush(stdout);
    for (int k = 0; k < 4; ++k) phases[m][k] = median(ph[k]);
    if (m == 0) {
      mode1.bits = 8.0 * median(gb) / std::max(1.0, median(tris));
      mode1.enc_geo = median(st[1]), mode1.dec_geo = median(st[3]);
      mode1.texture_and_encode = median(st[0]) + median(st[1]) + median(st[2]);
      mode1.tris = median(tris);
    }
  }
  std::printf("\ngeometry: the grid payload (TPM4: the reconstructor's grid bits, the mesh rebuilt by marching cubes); mesh b/t:\n"
              "the same mesh as the mesh payload (TPG2), bits per triangle\n");
  std::printf("\ntexture generation by part, ms (medians): weights (with the centroids' depth projections), texel projections\n"
              "(below texture level 1 with the colour downsampled where they fall), grouping by sensor, raster and blend\n");
  for (size_t m = 0; m < table.size(); ++m)
    std::printf("%-7s %7.2f %7.2f %7.2f %7.2f\n", table[m].name, phases[m][0], phases[m][1], phases[m][2], phases[m][3]);
  // The codec issue's targets, on the mode I frame, one thread. The geometry's are stated for
  // 44k triangles: the codec's times grow with the triangles, so they are also given scaled
  // to 44k, and judged so (the mode I frame has 54k since the fill of unmeasured voxels).
  auto verdict = [](bool ok) { return ok ? "met" : "not"; };
  const double to44k = mode1.tris > 0 ? 44000.0 / mode1.tris : 1.0;
  std::printf("\nmode I targets (%.0f triangles, one thread):\n", mode1.tris);
  std::printf("  geometry bits per triangle   %6.1f    target <= 28   %s\n", mode1.bits, verdict(mode1.bits <= 28.0));
  std::printf("  geometry encode ms           %6.2f    target <  3    %s   (%.2f per 44k triangles)\n", mode1.enc_geo,
              verdict(mode1.enc_geo * to44k < 3.0), mode1.enc_geo * to44k);
  std::printf("  geometry decode ms           %6.2f    target <  2    %s   (%.2f per 44k triangles; with the texture coordinates)\n",
              mode1.dec_geo, verdict(mode1.dec_geo * to44k < 2.0), mode1.dec_geo * to44k);
  std::printf("  texture + all encoding ms    %6.2f    aim    <  6    %s\n", mode1.texture_and_encode, verdict(mode1.texture_and_encode < 6.0));
  // The moonshot: Google Draco's size at 16-bit precision (about 14.5 bits per triangle) at a
  // quarter of its encode time (about 13 ms for 44k triangles), the figures the issue gives.
  std::printf("  moonshot: Draco's 14.5 bits per triangle at a quarter of its 13 ms per 44k: %s (%.1f bits, %.2f ms per 44k)\n",
              verdict(mode1.bits <= 14.5 && mode1.enc_geo * to44k <= 13.0 / 4), mode1.bits, mode1.enc_geo * to44k);
  return 0;
}
