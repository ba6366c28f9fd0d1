// Feedback construction and validation (client side, wire), and the scene server's ordered
// shared state.
#include <gtest/gtest.h>

#include <cmath>
#include <glm/gtc/matrix_transform.hpp>

#include "tp/recon/eye_views.h"
#include "scene_state.h"
#include "wire/capture_wire.h"
#include "wire/feedback_wire.h"

namespace tp {
namespace {

TEST(EyeViews, StereoEyesSeeTheirTarget) {
  glm::mat4 head = scene_from_head_look_at({0, -2, 1.7f}, {0, 0, 1.2f});
  auto eyes = user_eyes(7, head, DisplayParams());
  ASSERT_EQ(eyes.size(), 2u);
  glm::vec3 left = glm::vec3(glm::inverse(eyes[0].view)[3]), right = glm::vec3(glm::inverse(eyes[1].view)[3]);
  EXPECT_NEAR(glm::length(right - left), 0.065f, 1e-5f);
  EXPECT_GT(right.x, left.x);  // looking along +y, right is +x
  for (const EyeView& e : eyes) {
    EXPECT_EQ(e.user_id, 7u);
    glm::vec4 clip = e.projection * e.view * glm::vec4(0, 0, 1.2f, 1);
    glm::vec3 ndc = glm::vec3(clip) / clip.w;
    EXPECT_LT(std::abs(ndc.x), 0.05f);
    EXPECT_LT(std::abs(ndc.y), 0.05f);
    EXPECT_GT(ndc.z, -1.f);
    EXPECT_LT(ndc.z, 1.f);
  }
  DisplayParams mono;
  mono.eye_separation_m = 0;
  EXPECT_EQ(user_eyes(1, head, mono).size(), 1u);
}

TEST(Feedback, GroupFeedbackRoundTripsOverTheWire) {
  auto a = user_eyes(1, scene_from_head_look_at({0, -2, 1.7f}, {0, 0, 1}), DisplayParams());
  auto b = user_eyes(2, scene_from_head_look_at({1, -2, 1.6f}, {0, 0, 1}), DisplayParams());
  ViewFeedback f = make_feedback(42, 123456, {a, b}, ReconstructionMode::kIII);
  ASSERT_EQ(f.eyes.size(), 4u);
  ASSERT_TRUE(validate_feedback(f).ok());
  v1::Feedback msg;
  wire::to_proto(f, &msg);
  auto back = wire::from_proto(msg);
  ASSERT_TRUE(back.ok()) << back.error();
  EXPECT_EQ(back->sequence, 42u);
  EXPECT_EQ(back->send_time_steady_us, 123456);
  EXPECT_EQ(back->mode, ReconstructionMode::kIII);
  EXPECT_TRUE(back->switches.occlusion_culling);
  EXPECT_FALSE(back->switches.level_of_detail);
  ASSERT_EQ(back->eyes.size(), 4u);
  EXPECT_EQ(back->eyes[3].user_id, 2u);
  EXPECT_EQ(back->eyes[2].view, f.eyes[2].view);
  EXPECT_EQ(back->eyes[1].projection, f.eyes[1].projection);
}

TEST(Feedback, BadFeedbackIsRejected) {
  auto eyes = user_eyes(1, scene_from_head_look_at({0, -2, 1.7f}, {0, 0, 1}), DisplayParams());
  v1::Feedback good;
  wire::to_proto(make_feedback(1, 0, {eyes}, ReconstructionMode::kIV), &good);
  auto expect_bad = [](const v1::Feedback& m, const std::string& text) {
    auto r = wire::from_proto(m);
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.error().find(text), std::string::npos) << r.error();
  };
  v1::Feedback m = good;
  m.mutable_eyes(0)->mutable_view()->set_m(3, NAN);
  expect_bad(m, "non-finite");
  m = good;
  m.mutable_eyes(1)->mutable_projection()->mutable_m()->RemoveLast();
  expect_bad(m, "16 values");
  m = good;
  m.clear_eyes();
  expect_bad(m, "1..16 eyes");
  m = good;
  for (int i = 0; i < 16; ++i) *m.add_eyes() = good.eyes(0);
  expect_bad(m, "1..16 eyes");
  m = good;
  for (int i = 0; i < 16; ++i) m.mutable_eyes(0)->mutable_projection()->set_m(i, 0.f);
  expect_bad(m, "singular");
  m = good;
  m.mutable_eyes(0)->mutable_view()->set_m(0, 3.f);  // scaled: not rigid
  expect_bad(m, "orthonormal");
  m = good;
  m.mutable_eyes(0)->mutable_projection()->set_m(0, 1e30f);
  expect_bad(m, "absurd");
  m = good;
  m.mutable_eyes(0)->set_viewport_width(0);
  expect_bad(m, "viewport");
  m = good;
  m.mutable_eyes(0)->set_viewport_height(1u << 30);
  expect_bad(m, "viewport");
  m = good;
  m.set_mode(v1::ReconstructionMode(99));
  expect_bad(m, "unknown reconstruction mode");
  m = good;
  m.set_lod_alpha(NAN);
  expect_bad(m, "lod_alpha");
}

v1::Mat4 translation(float x, float y, float z) {
  v1::Mat4 m;
  wire::to_proto(glm::translate(glm::mat4(1.f), {x, y, z}), &m);
  return m;
}

v1::Party site(const std::string& id) {
  v1::Party p;
  p.set_party_id(id);
  p.set_kind(v1::PARTY_SITE);
  p.mutable_site()->set_avatar_endpoint("127.0.0.1:5000");
  *p.mutable_site()->mutable_scene_from_volume() = translation(1, 2, 0);
  return p;
}

TEST(SceneState, ChangesAreNumberedAndLateJoinersConverge) {
  v1::SceneObject statue;
  statue.set_object_id("statue");
  *statue.mutable_scene_from_object() = translation(0, 0, 0);
  SceneState state({statue});
  std::vector<v1::SceneUpdate> log;
  // Applies one change through `change(update)` and logs the update it produced.
  auto push = [&](auto change) {
    v1::SceneUpdate u;
    Result<uint64_t> r = change(&u);
    ASSERT_TRUE(r.ok()) << r.error();
    EXPECT_EQ(*r, log.size() + 1);
    EXPECT_EQ(u.sequence(), *r);
    log.push_back(u);
  };
  push([&](v1::SceneUpdate* up) { return state.add_party(site("A"), up); });
  v1::SceneSnapshot at1 = state.snapshot();
  v1::Party client;
  client.set_party_id("C");
  client.set_kind(v1::PARTY_CLIENT);
  client.mutable_client()->add_users()->set_user_id(1);
  client.mutable_client()->add_users()->set_user_id(2);
  push([&](v1::SceneUpdate* up) { return state.add_party(client, up); });
  v1::ObjectTransform t;
  t.set_object_id("statue");
  *t.mutable_scene_from_object() = translation(3, 0, 0);
  push([&](v1::SceneUpdate* up) { return state.set_object_transform("C", t, up); });
  v1::Navigation n;
  n.set_party_id("C");
  *n.mutable_scene_from_platform() = translation(0, -4, 0);
  push([&](v1::SceneUpdate* up) { return state.set_navigation("C", n, up); });
  v1::AvatarPlacement p;
  p.set_site_party_id("A");
  *p.mutable_scene_from_volume() = translation(5, 5, 0);
  push([&](v1::SceneUpdate* up) { return state.set_avatar_placement("A", p, up); });
  push([&](v1::SceneUpdate* up) { return state.remove_party("A", up); });
  EXPECT_EQ(state.last_sequence(), 6u);

  // A late joiner that got the snapshot after update 1 and then updates 2.. ends up equal.
  v1::SceneSnapshot late = at1;
  for (size_t i = 1; i < log.size(); ++i) ASSERT_TRUE(apply_update(log[i], late).ok());
  EXPECT_EQ(late.SerializeAsString(), state.snapshot().SerializeAsString());
  ASSERT_EQ(late.objects_size(), 1);
  EXPECT_FLOAT_EQ(late.objects(0).scene_from_object().m(12), 3.f);
}

TEST(SceneState, BadChangesAreRejectedWithoutEffect) {
  SceneState state;
  v1::SceneUpdate u;
  ASSERT_TRUE(state.add_party(site("A"), &u).ok());
  EXPECT_FALSE(state.add_party(site("A"), &u).ok());
  v1::Party bad = site("B");
  bad.mutable_site()->mutable_scene_from_volume()->set_m(0, NAN);
  EXPECT_FALSE(state.add_party(bad, &u).ok());
  v1::ObjectTransform t;
  t.set_object_id("nothing");
  *t.mutable_scene_from_object() = translation(0, 0, 0);
  EXPECT_FALSE(state.set_object_transform("A", t, &u).ok());
  v1::Navigation n;
  n.set_party_id("ghost");
  *n.mutable_scene_from_platform() = translation(0, 0, 0);
  EXPECT_FALSE(state.set_navigation("A", n, &u).ok());
  v1::Party empty_client;
  empty_client.set_party_id("C");
  empty_client.set_kind(v1::PARTY_CLIENT);
  EXPECT_FALSE(state.add_party(empty_client, &u).ok());
  EXPECT_FALSE(state.remove_party("ghost", &u).ok());
  EXPECT_EQ(state.last_sequence(), 1u);
  EXPECT_EQ(state.party_count(), 1u);
}

}  // namespace
}  // namespace tp
