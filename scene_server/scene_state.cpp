#include "scene_state.h"

#include <chrono>
#include <cmath>

#include "tp/calib/sensor_model.h"
#include "wire/capture_wire.h"

namespace tp {

namespace {

Status check_transform(const v1::Mat4& m, const char* what) {
  glm::mat4 g;
  TP_RETURN_IF_ERROR(wire::from_proto(m, g, what));
  // Scene transforms may scale uniformly, but must be affine and non-singular.
  if (std::abs(g[0][3]) > 1e-6f || std::abs(g[1][3]) > 1e-6f || std::abs(g[2][3]) > 1e-6f || std::abs(g[3][3] - 1.f) > 1e-6f)
    return Status::error(std::string(what) + ": last row must be 0 0 0 1");
  if (std::abs(glm::determinant(glm::mat3(g))) < 1e-9f) return Status::error(std::string(what) + ": singular");
  return Status::ok_status();
}

int64_t wall_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
}

}  // namespace

SceneState::SceneState(const std::vector<v1::SceneObject>& objects) {
  for (const auto& o : objects) objects_[o.object_id()] = o;
}

uint64_t SceneState::stamp(const std::string& origin, v1::SceneUpdate* update) {
  update->set_sequence(++sequence_);
  update->set_server_wall_us(wall_us());
  update->set_origin_party_id(origin);
  return sequence_;
}

Result<uint64_t> SceneState::add_party(const v1::Party& party, v1::SceneUpdate* update) {
  if (party.party_id().empty()) return Status::error("party id is empty");
  if (parties_.count(party.party_id())) return Status::error("party " + party.party_id() + " already joined");
  if (party.kind() == v1::PARTY_SITE) TP_RETURN_IF_ERROR(check_transform(party.site().scene_from_volume(), "scene_from_volume"));
  if (party.kind() == v1::PARTY_CLIENT && (party.client().users_size() < 1 || party.client().users_size() > 8))
    return Status::error("a client needs 1..8 users");
  parties_[party.party_id()] = party;
  *update->mutable_party_joined() = party;
  return stamp("", update);
}

Result<uint64_t> SceneState::remove_party(const std::string& id, v1::SceneUpdate* update) {
  if (!parties_.erase(id)) return Status::error("unknown party " + id);
  navigation_.erase(id);
  update->set_party_left(id);
  return stamp("", update);
}

Result<uint64_t> SceneState::set_object_transform(const std::string& origin, const v1::ObjectTransform& t,
                                                  v1::SceneUpdate* update) {
  auto it = objects_.find(t.object_id());
  if (it == objects_.end()) return Status::error("unknown object " + t.object_id());
  TP_RETURN_IF_ERROR(check_transform(t.scene_from_object(), "scene_from_object"));
  *it->second.mutable_scene_from_object() = t.scene_from_object();
  *update->mutable_object_transform() = t;
  return stamp(origin, update);
}

Result<uint64_t> SceneState::set_avatar_placement(const std::string& origin, const v1::AvatarPlacement& p,
                                                  v1::SceneUpdate* update) {
  auto it = parties_.find(p.site_party_id());
  if (it == parties_.end() || it->second.kind() != v1::PARTY_SITE) return Status::error("unknown site " + p.site_party_id());
  TP_RETURN_IF_ERROR(check_transform(p.scene_from_volume(), "scene_from_volume"));
  *it->second.mutable_site()->mutable_scene_from_volume() = p.scene_from_volume();
  *update->mutable_avatar_placement() = p;
  return stamp(origin, update);
}

Result<uint64_t> SceneState::set_navigation(const std::string& origin, const v1::Navigation& n, v1::SceneUpdate* update) {
  if (!parties_.count(n.party_id())) return Status::error("unknown party " + n.party_id());
  TP_RETURN_IF_ERROR(check_transform(n.scene_from_platform(), "scene_from_platform"));
  navigation_[n.party_id()] = n;
  *update->mutable_navigation() = n;
  return stamp(origin, update);
}

v1::SceneSnapshot SceneState::snapshot() const {
  v1::SceneSnapshot s;
  for (const auto& [id, p] : parties_) *s.add_parties() = p;
  for (const auto& [id, o] : objects_) *s.add_objects() = o;
  for (const auto& [id, n] : navigation_) *s.add_navigation() = n;
  return s;
}

Status apply_update(const v1::SceneUpdate& u, v1::SceneSnapshot& s) {
  auto find_party = [&](const std::string& id) -> v1::Party* {
    for (auto& p : *s.mutable_parties())
      if (p.party_id() == id) return &p;
    return nullptr;
  };
  switch (u.change_case()) {
    case v1::SceneUpdate::kSnapshot:
      s = u.snapshot();
      return Status::ok_status();
    case v1::SceneUpdate::kPartyJoined:
      *s.add_parties() = u.party_joined();
      return Status::ok_status();
    case v1::SceneUpdate::kPartyLeft: {
      auto* ps = s.mutable_parties();
      for (int i = 0; i < ps->size(); ++i)
        if (ps->Get(i).party_id() == u.party_left()) {
          ps->DeleteSubrange(i, 1);
          return Status::ok_status();
        }
      return Status::error("update removes unknown party " + u.party_left());
    }
    case v1::SceneUpdate::kObjectTransform:
      for (auto& o : *s.mutable_objects())
        if (o.object_id() == u.object_transform().object_id()) {
          *o.mutable_scene_from_object() = u.object_transform().scene_from_object();
          return Status::ok_status();
        }
      return Status::error("update moves unknown object " + u.object_transform().object_id());
    case v1::SceneUpdate::kAvatarPlacement:
      if (v1::Party* p = find_party(u.avatar_placement().site_party_id())) {
        *p->mutable_site()->mutable_scene_from_volume() = u.avatar_placement().scene_from_volume();
        return Status::ok_status();
      }
      return Status::error("update places unknown site");
    case v1::SceneUpdate::kNavigation: {
      for (auto& n : *s.mutable_navigation())
        if (n.party_id() == u.navigation().party_id()) {
          n = u.navigation();
          return Status::ok_status();
        }
      *s.add_navigation() = u.navigation();
      return Status::ok_status();
    }
    case v1::SceneUpdate::kSessionClosed:
      return Status::ok_status();
    default:
      return Status::error("empty scene update");
  }
}

}  // namespace tp
