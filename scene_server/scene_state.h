// The shared scene state of one session, kept by the scene server: the roster of parties,
// scene objects, avatar placements and navigation. Every accepted change gets the next
// session-wide sequence number, so all participants apply changes in one order; a late joiner
// starts from snapshot() and continues with updates after last_sequence().
#pragma once

#include <map>
#include <string>

#include "tp/core/status.h"
#include "tp/v1/scene.pb.h"

namespace tp {

class SceneState {
 public:
  explicit SceneState(const std::vector<v1::SceneObject>& objects = {});

  // Validates a change (known ids, finite rigid-enough matrices), applies it and fills
  // `update` with its sequence number; on error nothing changes.
  Result<uint64_t> add_party(const v1::Party& party, v1::SceneUpdate* update);
  Result<uint64_t> remove_party(const std::string& party_id, v1::SceneUpdate* update);
  Result<uint64_t> set_object_transform(const std::string& origin, const v1::ObjectTransform& t, v1::SceneUpdate* update);
  Result<uint64_t> set_avatar_placement(const std::string& origin, const v1::AvatarPlacement& p, v1::SceneUpdate* update);
  Result<uint64_t> set_navigation(const std::string& origin, const v1::Navigation& n, v1::SceneUpdate* update);

  v1::SceneSnapshot snapshot() const;
  uint64_t last_sequence() const { return sequence_; }
  bool has_party(const std::string& id) const { return parties_.count(id) > 0; }
  size_t party_count() const { return parties_.size(); }

 private:
  uint64_t stamp(const std::string& origin, v1::SceneUpdate* update);
  uint64_t sequence_ = 0;
  std::map<std::string, v1::Party> parties_;
  std::map<std::string, v1::SceneObject> objects_;
  std::map<std::string, v1::Navigation> navigation_;
};

// Applies an update to a snapshot, as a participant does (used by clients and the tests).
Status apply_update(const v1::SceneUpdate& update, v1::SceneSnapshot& state);

}  // namespace tp
