// A subject loaded from a mesh file through assimp: textured from the file's base-colour
// texture (embedded or beside the file) or, for untextured meshes, from a procedural clothing
// texture on cylindrical coordinates; skinned by the file's first skeletal animation.
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <assimp/Importer.hpp>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "tp/capture/subject.h"
#include "tp/core/image_codec.h"

namespace tp {

namespace {

glm::mat4 to_glm(const aiMatrix4x4& m) { return glm::transpose(glm::make_mat4(&m.a1)); }

struct Influence {
  uint32_t vertex;
  uint32_t bone;
  float weight;
};

struct NodeInfo {
  const aiNode* node;
  int parent;
  const aiNodeAnim* channel = nullptr;
};

template <class Key>
size_t key_before(const Key* keys, unsigned n, double t) {
  size_t i = 0;
  while (i + 1 < n && keys[i + 1].mTime <= t) ++i;
  return i;
}

glm::mat4 channel_transform(const aiNodeAnim* ch, double t) {
  glm::vec3 pos(0.f), scl(1.f);
  glm::quat rot(1, 0, 0, 0);
  if (ch->mNumPositionKeys) {
    size_t i = key_before(ch->mPositionKeys, ch->mNumPositionKeys, t);
    size_t j = std::min<size_t>(i + 1, ch->mNumPositionKeys - 1);
    const auto &a = ch->mPositionKeys[i], &b = ch->mPositionKeys[j];
    float f = j > i && b.mTime > a.mTime ? float(std::clamp((t - a.mTime) / (b.mTime - a.mTime), 0.0, 1.0)) : 0.f;
    pos = glm::mix(glm::vec3(a.mValue.x, a.mValue.y, a.mValue.z), glm::vec3(b.mValue.x, b.mValue.y, b.mValue.z), f);
  }
  if (ch->mNumRotationKeys) {
    size_t i = key_before(ch->mRotationKeys, ch->mNumRotationKeys, t);
    size_t j = std::min<size_t>(i + 1, ch->mNumRotationKeys - 1);
    const auto &a = ch->mRotationKeys[i], &b = ch->mRotationKeys[j];
    float f = j > i && b.mTime > a.mTime ? float(std::clamp((t - a.mTime) / (b.mTime - a.mTime), 0.0, 1.0)) : 0.f;
    rot = glm::slerp(glm::quat(a.mValue.w, a.mValue.x, a.mValue.y, a.mValue.z),
                     glm::quat(b.mValue.w, b.mValue.x, b.mValue.y, b.mValue.z), f);
  }
  if (ch->mNumScalingKeys) {
    const auto& a = ch->mScalingKeys[key_before(ch->mScalingKeys, ch->mNumScalingKeys, t)];
    scl = glm::vec3(a.mValue.x, a.mValue.y, a.mValue.z);
  }
  return glm::translate(glm::mat4(1.f), pos) * glm::mat4_cast(rot) * glm::scale(glm::mat4(1.f), scl);
}

// A procedural clothing texture for untextured meshes, indexed by (angle, height) in [0, 1]^2:
// hair, skin, a striped shirt, denim trousers and shoes by height band.
std::shared_ptr<ColorImage> clothing_texture() {
  const int n = 1024;
  auto tex = std::make_shared<ColorImage>(n, n, 3);
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) {
      float h = 1.f - (y + 0.5f) / n;  // height fraction
      float u = (x + 0.5f) / n;
      glm::vec3 c;
      if (h > 0.93f) c = {0.23f, 0.14f, 0.08f};
      else if (h > 0.82f) c = {0.87f, 0.66f, 0.53f};
      else if (h > 0.50f) c = std::fmod(h * 60.f, 1.f) < 0.3f ? glm::vec3(0.92f, 0.9f, 0.86f) : glm::vec3(0.78f, 0.16f, 0.14f);
      else if (h > 0.05f) c = glm::vec3(0.2f, 0.28f, 0.48f) * ((x + y) % 8 < 4 ? 1.f : 0.9f);
      else c = {0.16f, 0.13f, 0.12f};
      if (h > 0.5f && h <= 0.82f && std::abs(u - 0.25f) < 0.04f && std::abs(h - 0.7f) < 0.05f) c = {0.1f, 0.18f, 0.45f};
      for (int k = 0; k < 3; ++k) tex->at(x, y, k) = uint8_t(std::lround(std::clamp(c[k], 0.f, 1.f) * 255.f));
    }
  return tex;
}

class MeshSubject : public Subject {
 public:
  std::string description() const override { return description_; }

  void pose(double t, TexturedMesh& out) const override {
    out.mesh.positions.resize(rest_.positions.size());
    if (animation_ && animate_) {
      const double tps = animation_->mTicksPerSecond > 0 ? animation_->mTicksPerSecond : 25.0;
      const double dur = animation_->mDuration > 0 ? animation_->mDuration : 1.0;
      const double ticks = std::fmod(t * tps, dur);
      std::vector<glm::mat4> global(nodes_.size());
      for (size_t i = 0; i < nodes_.size(); ++i) {
        glm::mat4 local = nodes_[i].channel ? channel_transform(nodes_[i].channel, ticks)
                                            : to_glm(nodes_[i].node->mTransformation);
        global[i] = nodes_[i].parent < 0 ? local : global[size_t(nodes_[i].parent)] * local;
      }
      std::vector<glm::mat4> bone(bone_node_.size());
      for (size_t b = 0; b < bone.size(); ++b) bone[b] = global[size_t(bone_node_[b])] * bone_offset_[b];
      std::vector<glm::vec3> skinned(rest_.positions.size(), glm::vec3(0.f));
      std::vector<float> wsum(rest_.positions.size(), 0.f);
      for (const Influence& in : influences_) {
        skinned[in.vertex] += in.weight * glm::vec3(bone[in.bone] * glm::vec4(file_positions_[in.vertex], 1.f));
        wsum[in.vertex] += in.weight;
      }
      for (size_t i = 0; i < skinned.size(); ++i) {
        glm::vec3 p = wsum[i] > 0 ? skinned[i] / wsum[i] : rest_file_world_[i];
        out.mesh.positions[i] = glm::vec3(normalize_ * glm::vec4(p, 1.f));
      }
    } else {
      out.mesh.positions = rest_.positions;
    }
    const float yaw = turn_period_s_ > 0 ? float(2 * M_PI * t / turn_period_s_) : 0.f;
    glm::mat4 turn = glm::rotate(glm::mat4(1.f), yaw, glm::vec3(0, 0, 1));
    for (glm::vec3& p : out.mesh.positions) p = glm::vec3(turn * glm::vec4(p, 1.f));
    out.mesh.uvs = rest_.uvs;
    out.mesh.triangles = rest_.triangles;
    out.mesh.compute_normals();
    out.texture = texture_;
  }

  Status load(const std::string& path, const MeshSubjectOptions& o) {
    animate_ = o.animate;
    turn_period_s_ = o.turn_period_s;
    importer_.SetPropertyInteger(AI_CONFIG_PP_SBP_REMOVE, aiPrimitiveType_POINT | aiPrimitiveType_LINE);
    const aiScene* scene = importer_.ReadFile(path, aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
                                                        aiProcess_SortByPType | aiProcess_LimitBoneWeights);
    if (!scene || !scene->mRootNode) return Status::error(path + ": " + importer_.GetErrorString());
    // Flatten the node tree (parents before children).
    std::vector<std::pair<const aiNode*, int>> stack{{scene->mRootNode, -1}};
    std::map<std::string, int> node_index;
    while (!stack.empty()) {
      auto [node, parent] = stack.back();
      stack.pop_back();
      int idx = int(nodes_.size());
      nodes_.push_back({node, parent});
      node_index[node->mName.C_Str()] = idx;
      for (unsigned c = node->mNumChildren; c-- > 0;) stack.push_back({node->mChildren[c], idx});
    }
    std::vector<glm::mat4> global(nodes_.size());
    for (size_t i = 0; i < nodes_.size(); ++i) {
      glm::mat4 local = to_glm(nodes_[i].node->mTransformation);
      global[i] = nodes_[i].parent < 0 ? local : global[size_t(nodes_[i].parent)] * local;
    }
    if (o.animate && scene->mNumAnimations > 0) {
      animation_ = scene->mAnimations[0];
      for (unsigned c = 0; c < animation_->mNumChannels; ++c) {
        auto it = node_index.find(animation_->mChannels[c]->mNodeName.C_Str());
        if (it != node_index.end()) nodes_[size_t(it->second)].channel = animation_->mChannels[c];
      }
    }
    // Collect the wanted meshes, in the rest pose of their nodes.
    const aiMaterial* material = nullptr;
    bool has_uvs = true;
    int meshes = 0;
    for (size_t n = 0; n < nodes_.size(); ++n) {
      const aiNode* node = nodes_[n].node;
      for (unsigned k = 0; k < node->mNumMeshes; ++k) {
        const aiMesh* m = scene->mMeshes[node->mMeshes[k]];
        if (!(m->mPrimitiveTypes & aiPrimitiveType_TRIANGLE)) continue;
        if (!o.part.empty() && std::string(m->mName.C_Str()).find(o.part) == std::string::npos &&
            std::string(node->mName.C_Str()).find(o.part) == std::string::npos)
          continue;
        ++meshes;
        if (!material) material = scene->mMaterials[m->mMaterialIndex];
        has_uvs = has_uvs && m->HasTextureCoords(0);
        const uint32_t base = uint32_t(file_positions_.size());
        for (unsigned v = 0; v < m->mNumVertices; ++v) {
          glm::vec3 p(m->mVertices[v].x, m->mVertices[v].y, m->mVertices[v].z);
          file_positions_.push_back(p);
          rest_file_world_.push_back(glm::vec3(global[n] * glm::vec4(p, 1.f)));
          rest_.uvs.push_back(m->HasTextureCoords(0) ? glm::vec2(m->mTextureCoords[0][v].x, 1.f - m->mTextureCoords[0][v].y)
                                                      : glm::vec2(0.f));
        }
        for (unsigned f = 0; f < m->mNumFaces; ++f) {
          const aiFace& face = m->mFaces[f];
          if (face.mNumIndices != 3) continue;
          rest_.triangles.push_back({base + face.mIndices[0], base + face.mIndices[1], base + face.mIndices[2]});
        }
        for (unsigned b = 0; b < m->mNumBones && animation_; ++b) {
          const aiBone* bone = m->mBones[b];
          auto it = node_index.find(bone->mName.C_Str());
          if (it == node_index.end()) continue;
          uint32_t bi = uint32_t(bone_node_.size());
          bone_node_.push_back(it->second);
          bone_offset_.push_back(to_glm(bone->mOffsetMatrix));
          for (unsigned w = 0; w < bone->mNumWeights; ++w)
            influences_.push_back({base + bone->mWeights[w].mVertexId, bi, bone->mWeights[w].mWeight});
        }
      }
    }
    if (meshes == 0 || rest_.triangles.empty())
      return Status::error(path + ": no triangle mesh" + (o.part.empty() ? "" : " named like '" + o.part + "'"));
    if (influences_.empty()) animation_ = nullptr;

    // Normalization: the file's up axis to z, feet on the floor, centred, scaled to height_m.
    glm::mat4 up(1.f);
    if (o.up_axis == 'y') up = glm::rotate(glm::mat4(1.f), float(M_PI / 2), glm::vec3(1, 0, 0));
    else if (o.up_axis != 'z') return Status::error("up axis must be 'y' or 'z'");
    glm::vec3 lo(1e30f), hi(-1e30f);
    for (const glm::vec3& p : rest_file_world_) {
      glm::vec3 q = glm::vec3(up * glm::vec4(p, 1.f));
      lo = glm::min(lo, q);
      hi = glm::max(hi, q);
    }
    const float tall = hi.z - lo.z;
    if (!(tall > 0) || !std::isfinite(tall)) return Status::error(path + ": degenerate mesh bounds");
    const float scale = o.height_m / tall;
    normalize_ = glm::scale(glm::mat4(1.f), glm::vec3(scale)) *
                 glm::translate(glm::mat4(1.f), -glm::vec3(0.5f * (lo.x + hi.x), 0.5f * (lo.y + hi.y), lo.z)) * up;
    rest_.positions.clear();
    for (const glm::vec3& p : rest_file_world_) rest_.positions.push_back(glm::vec3(normalize_ * glm::vec4(p, 1.f)));

    texture_ = has_uvs && material ? load_texture(scene, material, path) : nullptr;
    if (!texture_) {
      // Cylindrical coordinates onto the clothing texture.
      texture_ = clothing_texture();
      for (size_t i = 0; i < rest_.positions.size(); ++i) {
        const glm::vec3& p = rest_.positions[i];
        float a = std::atan2(p.y, p.x);
        rest_.uvs[i] = {float(a / (2 * M_PI) + 0.5), 1.f - p.z / o.height_m};
      }
    }
    description_ = std::filesystem::path(path).filename().string() + ", " + std::to_string(rest_.triangles.size()) +
                   " triangles" + (animation_ ? ", skinned animation" : "") +
                   (has_uvs && material ? "" : ", procedural texture");
    return Status::ok_status();
  }

 private:
  std::shared_ptr<const ColorImage> load_texture(const aiScene* scene, const aiMaterial* mat, const std::string& path) {
    aiString tex_path;
    if (mat->GetTexture(aiTextureType_BASE_COLOR, 0, &tex_path) != AI_SUCCESS &&
        mat->GetTexture(aiTextureType_DIFFUSE, 0, &tex_path) != AI_SUCCESS)
      return nullptr;
    cv::Mat img;
    if (const aiTexture* emb = scene->GetEmbeddedTexture(tex_path.C_Str())) {
      if (emb->mHeight == 0) {
        cv::Mat buf(1, int(emb->mWidth), CV_8UC1, emb->pcData);
        img = cv::imdecode(buf, cv::IMREAD_COLOR);
      }
    } else {
      std::string file = (std::filesystem::path(path).parent_path() / tex_path.C_Str()).string();
      img = cv::imread(file, cv::IMREAD_COLOR);
    }
    if (img.empty()) return nullptr;
    cv::cvtColor(img, img, cv::COLOR_BGR2RGB);
    auto tex = std::make_shared<ColorImage>(img.cols, img.rows, 3);
    for (int y = 0; y < img.rows; ++y) std::memcpy(tex->row(y), img.ptr<uint8_t>(y), size_t(img.cols) * 3);
    return tex;
  }

  Assimp::Importer importer_;  // owns the scene the animation pointers refer to
  std::vector<NodeInfo> nodes_;
  const aiAnimation* animation_ = nullptr;
  bool animate_ = true;
  double turn_period_s_ = 10.0;
  std::vector<glm::vec3> file_positions_;   // mesh-space, as in the file (skinning input)
  std::vector<glm::vec3> rest_file_world_;  // rest pose through the node transforms
  std::vector<int> bone_node_;
  std::vector<glm::mat4> bone_offset_;
  std::vector<Influence> influences_;
  glm::mat4 normalize_{1.f};
  TriMesh rest_;
  std::shared_ptr<const ColorImage> texture_;
  std::string description_;
};

}  // namespace

Result<std::unique_ptr<Subject>> load_mesh_subject(const std::string& path, const MeshSubjectOptions& options) {
  if (!std::filesystem::exists(path)) return Status::error(path + ": no such file");
  if (!(options.height_m > 0.1f && options.height_m < 5.f)) return Status::error("subject height must be 0.1..5 m");
  auto s = std::make_unique<MeshSubject>();
  TP_RETURN_IF_ERROR(s->load(path, options));
  return std::unique_ptr<Subject>(std::move(s));
}

}  // namespace tp
