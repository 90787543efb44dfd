// The support-constraint stage for one character, compiled for the CPU: a transcription of
// crowdsync/pose/_constraints.py's _step (with _ik.py's two_bone_ik, turn_foot, yaw_of and
// _positions.wrap_angle), each block below one paragraph of _step in its order, in float32
// (the build has -ffp-contract=off, so no product is fused into an add).
//
// Where it is not the XLA program's rounding (the tests hold the two to stated tolerances,
// not to the bit): XLA:CPU has its own exp / sqrt / atan2 / sin / cos and may fuse or reorder
// a few sums; this file uses libm's and sums the coordinates in order. One shortcut: only the
// ankle and toe of the foot placed at the landing and of the fully locked foot are computed
// (the only points of them _step reads).
//
// jnp semantics kept: jnp.maximum / minimum / clip propagate NaN; jnp.mod is fmodf with the
// divisor's sign; jnp.where is a select.
#include "constraints.h"

#include <cmath>
#include <cstdint>
#include <limits>

namespace cs {
namespace {

inline bool isnan_(float x) { return x != x; }
// NaN propagating without a branch (a NaN a is kept; a NaN b fails the comparison and is taken).
inline float max_(float a, float b) { return (a > b) | isnan_(a) ? a : b; }
inline float min_(float a, float b) { return (a < b) | isnan_(a) ? a : b; }
inline float clip_(float x, float lo, float hi) { return min_(max_(x, lo), hi); }
inline float mod_(float x, float y) {
  float r = std::fmod(x, y);
  return (r != 0.0f && ((r < 0.0f) != (y < 0.0f))) ? r + y : r;
}

constexpr float kPi = 3.14159265358979323846f;
constexpr float kTwoPi = 6.28318530717958647692f;
constexpr float kEps = 1e-9f;  // _ik._EPS

struct V3 { float x, y, z; };
inline V3 operator+(V3 a, V3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline V3 operator-(V3 a, V3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline V3 operator*(float s, V3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline V3 mul(V3 a, float s) { return {a.x * s, a.y * s, a.z * s}; }
inline V3 div(V3 a, float s) { return {a.x / s, a.y / s, a.z / s}; }
inline float dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline float norm(V3 a) { return std::sqrt(dot(a, a)); }
inline float norm_xz(float x, float z) { return std::sqrt(x * x + z * z); }
inline V3 lerp(V3 a, V3 b, float t) { return a + t * (b - a); }
inline float lerpf(float a, float b, float t) { return a + t * (b - a); }
inline V3 load(const float* p) { return {p[0], p[1], p[2]}; }
inline void store(float* p, V3 v) { p[0] = v.x, p[1] = v.y, p[2] = v.z; }
inline float smooth(float w) { return w * w * (3.0f - 2.0f * w); }
inline float wrap_angle(float t) { return mod_(t + kPi, kTwoPi) - kPi; }
inline float yaw_of(V3 v) { return std::atan2(v.x, v.z); }

// _ik._unit: x / max(|x|, eps), and |x|.
inline V3 unit(V3 v, float* n_out = nullptr) {
  const float n = norm(v);
  if (n_out) *n_out = n;
  return div(v, max_(n, kEps));
}
// _ik._reject: v without its component along the unit vector u.
inline V3 reject(V3 v, V3 u) { return v - mul(u, dot(v, u)); }
inline V3 any_perpendicular(V3 u) {
  const V3 ref = std::fabs(u.x) < 0.9f ? V3{1.0f, 0.0f, 0.0f} : V3{0.0f, 0.0f, 1.0f};
  return unit(reject(ref, u));
}

struct Leg { V3 knee, ankle; float stretch; };

// _ik.two_bone_ik (with a hint and straight).
Leg two_bone_ik(V3 hip, V3 knee, V3 ankle, V3 target, V3 hint, float max_stretch, float straight) {
  const float l1 = norm(knee - hip);
  const float l2 = norm(ankle - knee);
  float d;
  V3 u = unit(target - hip, &d);
  if (!(d > kEps)) u = unit(ankle - hip);
  const float lmax = l1 + l2;
  const float s_max = 1.0f + max_stretch;
  const float stretch = clip_(d / max_(lmax, kEps), 1.0f, s_max);
  const float a = l1 * stretch;
  const float b = l2 * stretch;
  const float dc = clip_(d, std::fabs(l1 - l2), lmax * stretch);
  const float x = (a * a - b * b + dc * dc) / (2.0f * max_(dc, kEps));
  const float h = std::sqrt(max_(a * a - x * x, 0.0f));
  float pn, an;
  V3 off = reject(knee - hip, u);
  V3 alt = unit(reject(hint, u), &an);
  const bool ok = an > 1e-6f;
  if (!ok) alt = any_perpendicular(u);
  // A nearly straight knee's offset loses what points backwards (against the hint).
  const float lim = straight * l1;
  if (ok && lim > 0.0f) {
    const float fade = clip_(2.0f - norm(off) / max_(lim, kEps), 0.0f, 1.0f);
    off = off + mul(alt, max_(-dot(off, alt), 0.0f) * fade);
  }
  V3 pole = unit(off, &pn);
  if (!(pn > 1e-3f * max_(l1, kEps))) pole = alt;
  pole = unit(reject(pole, u));
  return Leg{hip + mul(u, x) + mul(pole, h), hip + mul(u, dc), stretch};
}

// _step's place() for one side's points: turned about the vertical through the pivot by
// s * wrap(lock_yaw - raw_yaw), the pivot carried towards the lock's (by s) in the ground plane.
struct Placement { V3 pivot, at; float c, s; };
inline Placement placement(V3 pivot, const float* held, float lock_yaw, float raw_yaw, float r, float sw) {
  const float hx = lerpf(held[0], held[2], r), hz = lerpf(held[1], held[3], r);
  const float ax = lerpf(pivot.x, hx, sw), az = lerpf(pivot.z, hz, sw);
  const float angle = sw * wrap_angle(lock_yaw - raw_yaw);
  // No turn (a lock of no weight): cos(±0) = 1, sin(±0) = ±0 without the calls.
  if (angle == 0.0f) return Placement{pivot, V3{ax, pivot.y, az}, 1.0f, angle};
  return Placement{pivot, V3{ax, pivot.y, az}, std::cos(angle), std::sin(angle)};
}
inline V3 place(const Placement& pl, V3 point) {  // _ik.turn_foot / yaw_rotate
  const V3 rel = point - pl.pivot;
  return pl.at + V3{rel.x * pl.c + rel.z * pl.s, rel.y, rel.z * pl.c - rel.x * pl.s};
}

void constrain_one(const ConsDims& d, const ConsLegs& legs, const ConsParams& prm, const ConsStateIn& st,
                   const ConsInputs& in, const ConsStateOut& ns, const ConsOutputs& out, int64_t c) {
  const int J = d.J, P = legs.P;
  const float dt = *in.dt;
  const float scale = in.scale[c];
  const float* p = in.positions + c * J * 3;
  const int8_t support = in.support[c];
  bool planted[2];
  planted[0] = support == DS || support == LS;
  planted[1] = support == DS || support == RS;
  // State.
  const float* s_off = st.offset + 3 * c;
  const float* s_weight = st.weight + 2 * c;
  const bool* s_planted = st.planted + 2 * c;
  const float* s_held = st.held + 8 * c;  // [side][ankle/toe][xz]
  const float* s_yaw = st.lock_yaw + 2 * c;
  const float* s_roll = st.roll + 2 * c;
  const float* s_heel = st.heel_min + 2 * c;
  const float* s_low = st.low_min + 2 * c;
  const float* s_prev = st.prev_feet + 12 * c;  // [side][ankle/toe][xyz]
  const float s_drop = st.drop[c];

  // --- locks: which feet the lock holds, which land, the lowest points since the landing
  V3 feet[2][2];
  for (int s = 0; s < 2; ++s) feet[s][0] = load(p + 3 * legs.ankle[s]), feet[s][1] = load(p + 3 * legs.toe[s]);
  const float lift = prm.lift_height * scale;
  const float slack = prm.slack * scale;
  float gap[2], low[2], low_min[2], heel_min[2], roll[2];
  bool holding[2], landed[2], waiting[2], anchor[2];
  for (int s = 0; s < 2; ++s) {
    low[s] = min_(feet[s][0].y, feet[s][1].y);
    float g0 = norm_xz(s_held[4 * s] - (feet[s][0].x + s_off[0]), s_held[4 * s + 1] - (feet[s][0].z + s_off[2]));
    float g1 = norm_xz(s_held[4 * s + 2] - (feet[s][1].x + s_off[0]), s_held[4 * s + 3] - (feet[s][1].z + s_off[2]));
    gap[s] = max_(g0, g1);
    const bool rose = low[s] > s_low[s] + lift;
    holding[s] = planted[s] || (s_planted[s] && !rose);
    landed[s] = holding[s] && !s_planted[s];
    low_min[s] = landed[s] ? low[s] : min_(s_low[s], low[s]);
    // The pivot rolls from the ankle to the toe as the blended heel rises.
    const float ank_y = feet[s][0].y;
    heel_min[s] = landed[s] ? ank_y : min_(s_heel[s], ank_y);
    const float rise = (ank_y - heel_min[s]) / max_(prm.heel_rise * scale, 1e-6f);
    roll[s] = landed[s] ? 0.0f : (holding[s] ? max_(s_roll[s], clip_(rise, 0.0f, 1.0f)) : s_roll[s]);
    // A foot the support plants while still above the floor is not locked yet (it waits).
    waiting[s] = holding[s] && (s_weight[s] <= 0.0f) && (prm.settle_height > 0.0f) &&
                 (low[s] - prm.floor > prm.settle_height * scale);
    anchor[s] = planted[s] && s_planted[s] && !landed[s] && !waiting[s];
  }

  // --- the support-anchored root, its return and its bounds
  float slide[2][2];
  for (int s = 0; s < 2; ++s) {
    const V3 a = lerp(feet[s][0], feet[s][1], roll[s]);
    const V3 b = lerp(load(s_prev + 6 * s), load(s_prev + 6 * s + 3), roll[s]);
    slide[s][0] = a.x - b.x, slide[s][1] = a.z - b.z;
  }
  const float na = (anchor[0] ? 1.0f : 0.0f) + (anchor[1] ? 1.0f : 0.0f);
  const float den = max_(na, 1.0f);
  const float share0 = (anchor[0] ? 1.0f : 0.0f) / den, share1 = (anchor[1] ? 1.0f : 0.0f) / den;
  float ox = s_off[0] - (share0 * slide[0][0] + share1 * slide[1][0]);
  float oz = s_off[2] - (share0 * slide[0][1] + share1 * slide[1][1]);
  const bool free_ = !(anchor[0] || anchor[1]);
  const float k = prm.restore_k;  // 1 - exp(-dt / max(restore_time, 1e-6)), the crowd's (constraints_range)
  float bx = ox * k, bz = oz * k;
  const float room = clip_(1.0f - max_(anchor[0] ? gap[0] : 0.0f, anchor[1] ? gap[1] : 0.0f) / max_(slack, 1e-6f),
                           0.0f, 1.0f);
  const float cap = (free_ ? prm.restore_speed : prm.restore_speed_held * room) * scale * dt;
  const float bk = min_(1.0f, cap / max_(norm_xz(bx, bz), 1e-12f));
  bx = bx * bk, bz = bz * bk;
  ox = ox - bx, oz = oz - bz;
  const float lim = min_(prm.max_drift * scale, prm.root_tolerance);
  const float ok = min_(1.0f, lim / max_(norm_xz(ox, oz), 1e-12f));
  ox = ox * ok, oz = oz * ok;
  const V3 offset{ox, 0.0f, oz};

  // --- the feet at the moved root: the lock at the landing, the weights, the placed feet
  V3 foot[2][CONS_MAX_FOOT];
  V3 pivot[2];
  float raw_yaw[2];
  for (int s = 0; s < 2; ++s) {
    for (int i = 0; i < P; ++i) foot[s][i] = load(p + 3 * legs.foot[s * P + i]) + offset;
    pivot[s] = lerp(foot[s][0], foot[s][1], roll[s]);
    raw_yaw[s] = yaw_of(foot[s][1] - foot[s][0]);
  }
  float held[2][4], lock_yaw[2], weight[2], sw[2], release_gap[2];
  bool released[2];
  Placement placed_at[2];
  V3 locked[2][2];
  for (int s = 0; s < 2; ++s) {
    // A landing locks the foot where it is now (under whatever lock is still easing out);
    // a waiting lock takes it anew every frame.
    const Placement now_at = placement(pivot[s], s_held + 4 * s, s_yaw[s], raw_yaw[s], roll[s], smooth(s_weight[s]));
    const V3 now0 = place(now_at, foot[s][0]), now1 = place(now_at, foot[s][1]);
    release_gap[s] = max_(norm(now0 - foot[s][0]), norm(now1 - foot[s][1]));
    released[s] = !holding[s] && s_planted[s] && (s_weight[s] > 0.0f);
    if (landed[s] || waiting[s]) {
      held[s][0] = now0.x, held[s][1] = now0.z, held[s][2] = now1.x, held[s][3] = now1.z;
      lock_yaw[s] = yaw_of(now1 - now0);
    } else {
      for (int i = 0; i < 4; ++i) held[s][i] = s_held[4 * s + i];
      lock_yaw[s] = s_yaw[s];
    }
    const float up =
        holding[s] ? (waiting[s] ? 0.0f : dt / max_(prm.ease_in, 1e-6f)) : -dt / max_(prm.ease_out, 1e-6f);
    weight[s] = clip_(s_weight[s] + up, 0.0f, 1.0f);
    sw[s] = smooth(weight[s]);
    const Placement lk = placement(pivot[s], held[s], lock_yaw[s], raw_yaw[s], roll[s], 1.0f);
    locked[s][0] = place(lk, foot[s][0]), locked[s][1] = place(lk, foot[s][1]);
    // At full weight the placed foot is the fully locked one (the same arithmetic).
    placed_at[s] = sw[s] == 1.0f ? lk : placement(pivot[s], held[s], lock_yaw[s], raw_yaw[s], roll[s], sw[s]);
  }

  // --- the hips: lowered while a lock pulls an ankle beyond hip_reach of its leg's length
  V3 hip[2], knee[2], target[2];
  float length[2], want = 0.0f;
  for (int s = 0; s < 2; ++s) {
    hip[s] = load(p + 3 * legs.hip[s]) + offset;
    knee[s] = load(p + 3 * legs.knee[s]) + offset;
    length[s] = norm(knee[s] - hip[s]) + norm(foot[s][0] - knee[s]);
    target[s] = place(placed_at[s], foot[s][0]);
    const float reach = prm.hip_reach * length[s];
    const float across = norm_xz(target[s].x - hip[s].x, target[s].z - hip[s].z);
    const float above = hip[s].y - target[s].y;
    const float need = reach > across ? above - std::sqrt(max_(reach * reach - across * across, 0.0f)) : above;
    const float w = max_(need, 0.0f) * sw[s];
    want = s == 0 ? w : max_(want, w);
  }
  want = min_(want, prm.hip_drop * scale);
  const float rate = prm.hip_speed * scale * dt;
  const float drop = max_(s_drop + clip_(want - s_drop, -rate, rate), 0.0f);
  const V3 down{0.0f, -drop, 0.0f};
  for (int s = 0; s < 2; ++s) hip[s] = hip[s] + down, knee[s] = knee[s] + down;

  // --- the body at the moved root, lowered
  float* o = out.out + c * J * 3;
  for (int j = 0; j < J; ++j) store(o + 3 * j, load(p + 3 * j) + offset + down);

  // --- the legs: knee damping, IK where a lock has weight (or the hips are lowered)
  float* tgt = out.target + 6 * c;
  bool bent[2];
  V3 fix[2];  // the ankle's correction by the IK (where the leg is bent), for its foot below
  for (int s = 0; s < 2; ++s) {
    const float soft = prm.knee_soft * length[s];
    const V3 to = target[s] - hip[s];
    const float dist = norm(to);
    const float start = length[s] - soft;
    const float dist2 =
        (soft > 0.0f && dist > start) ? start + soft * (1.0f - std::exp(-(dist - start) / max_(soft, 1e-9f))) : dist;
    const V3 aim = hip[s] + mul(to, dist2 / max_(dist, 1e-12f));
    // A straight blended leg gives no pole: its knee bends towards the foot as the lock placed it.
    const V3 hint = place(placed_at[s], foot[s][1]) - target[s];
    const Leg sol = two_bone_ik(hip[s], knee[s], foot[s][0] + down, aim, hint, prm.max_stretch, prm.knee_straight);
    const float miss = norm(sol.ankle - target[s]);
    const bool active = sw[s] > 0.0f;
    bent[s] = active || drop > 0.0f;
    fix[s] = sol.ankle - target[s];
    store(tgt + 3 * s, target[s]);
    out.miss[2 * c + s] = active ? miss : 0.0f;
    out.stretch[2 * c + s] = active ? sol.stretch : 1.0f;
    if (bent[s]) {
      store(o + 3 * legs.knee[s], sol.knee);
    }
    // The reach clamped: a fully locked foot the leg cannot reach is dragged to the ankle.
    float dx = 0.0f, dz = 0.0f;
    if (sw[s] >= 1.0f) dx = fix[s].x, dz = fix[s].z;
    // A held foot past the slack follows its blend, by the excess, at up to follow_speed,
    // while the other foot anchors the root.
    const bool follow = holding[s] && !landed[s] && (sw[s] >= 1.0f) && anchor[1 - s];
    const V3 a = lerp(foot[s][0], foot[s][1], roll[s]), b = lerp(locked[s][0], locked[s][1], roll[s]);
    float tx = (a.x - b.x) - dx, tz = (a.z - b.z) - dz;
    const float far = norm_xz(tx, tz);
    const float step = min_(prm.follow_speed * scale * dt, max_(far - slack, 0.0f));
    const float f = step / max_(far, 1e-12f);
    tx = tx * f, tz = tz * f;
    if (follow) dx = dx + tx, dz = dz + tz;
    float* h = ns.held + 8 * c + 4 * s;
    h[0] = locked[s][0].x + dx, h[1] = locked[s][0].z + dz, h[2] = locked[s][1].x + dx, h[3] = locked[s][1].z + dz;
  }
  // Written after both knees: the feet (a foot joint listed twice is written twice alike).
  for (int s = 0; s < 2; ++s) {
    if (!bent[s]) continue;  // a free leg keeps its blended foot (the body's copy above)
    for (int i = 0; i < P; ++i) {
      const V3 pt = load(p + 3 * legs.foot[s * P + i]) + offset;
      store(o + 3 * legs.foot[s * P + i], place(placed_at[s], pt) + fix[s]);
    }
  }

  // --- the new state and the report
  store(ns.offset + 3 * c, offset);
  ns.drop[c] = drop;
  for (int s = 0; s < 2; ++s) {
    const int64_t i = 2 * c + s;
    ns.weight[i] = weight[s];
    ns.planted[i] = holding[s];
    ns.lock_yaw[i] = lock_yaw[s];
    ns.roll[i] = roll[s];
    ns.heel_min[i] = heel_min[s];
    ns.low_min[i] = low_min[s];
    store(ns.prev_feet + 12 * c + 6 * s, feet[s][0]);
    store(ns.prev_feet + 12 * c + 6 * s + 3, feet[s][1]);
    out.report_weight[i] = sw[s];
    out.report_planted[i] = planted[s];
    out.released[i] = released[s];
    out.release_gap[i] = released[s] ? release_gap[s] : 0.0f;
  }
}

}  // namespace

void constraints_range(const ConsDims& d, const ConsLegs& legs, const ConsParams& prm, const ConsStateIn& s,
                       const ConsInputs& in, const ConsStateOut& ns, const ConsOutputs& out, int64_t n0, int64_t n1) {
  ConsParams p = prm;
  p.restore_k = 1.0f - std::exp(-*in.dt / max_(prm.restore_time, 1e-6f));  // the same for every character
  for (int64_t c = n0; c < n1; ++c) constrain_one(d, legs, p, s, in, ns, out, c);
}

}  // namespace cs
