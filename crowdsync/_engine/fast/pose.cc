// The pose stage for one character, compiled for the CPU: a transcription of
// crowdsync/pose/_rigpose.py's _pose_crowd (slerp=False): _sample_stage (with _speeds and
// _positions.frame_weights), _blend_samples, _root_stage (with integrate_root), _fk_stage
// (_fk_levels) and _output_stage, each stage a block below in that order, operation for
// operation in float32 (the build has -ffp-contract=off, so no product is fused into an add).
//
// Where it is not the XLA program's rounding (the tests hold the two to stated tolerances,
// not to the bit): XLA:CPU contracts some products and adds into FMAs and has its own
// sin / cos; this file uses libm's sinf / cosf and no FMA. One shortcut: a sample of weight
// 0 is left out of the blend's sums (XLA adds its zero products; the sums differ at most in
// the sign of a zero), which makes the blend cost what the playing clips cost.
//
// jnp semantics kept: jnp.maximum / minimum / clip propagate NaN; jnp.mod is fmodf with the
// divisor's sign; jnp.take(mode="clip") clamps every index; jnp.argmax is the first maximum.
#include "pose.h"

#include <cmath>
#include <cstdint>
#include <limits>

namespace cs {
namespace {

inline bool isnan_(float x) { return x != x; }
inline float max_(float a, float b) { return isnan_(a) || isnan_(b) ? std::numeric_limits<float>::quiet_NaN() : (a > b ? a : b); }
inline float min_(float a, float b) { return isnan_(a) || isnan_(b) ? std::numeric_limits<float>::quiet_NaN() : (a < b ? a : b); }
inline float clip_(float x, float lo, float hi) { return min_(max_(x, lo), hi); }
inline float mod_(float x, float y) {
  float r = std::fmod(x, y);
  return (r != 0.0f && ((r < 0.0f) != (y < 0.0f))) ? r + y : r;
}
inline int64_t clampi(int64_t x, int64_t lo, int64_t hi) { return x < lo ? lo : (x > hi ? hi : x); }
inline int32_t floor_i(float x) { return static_cast<int32_t>(std::floor(x)); }

constexpr float kPi = 3.14159265358979323846f;
constexpr float kTwoPi = 6.28318530717958647692f;

struct Quat { float x, y, z, w; };

// _qmul: the Hamilton product a b.
inline Quat qmul(const Quat& a, const Quat& b) {
  return {a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y, a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
          a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w, a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z};
}

// _qrot: q v q* for a unit q.
inline void qrot(const Quat& q, float vx, float vy, float vz, float* r) {
  float tx = 2.0f * (q.y * vz - q.z * vy), ty = 2.0f * (q.z * vx - q.x * vz), tz = 2.0f * (q.x * vy - q.y * vx);
  r[0] = vx + q.w * tx + (q.y * tz - q.z * ty);
  r[1] = vy + q.w * ty + (q.z * tx - q.x * tz);
  r[2] = vz + q.w * tz + (q.x * ty - q.y * tx);
}

// _normalize4 of the [4, J] block m, in place.
inline void normalize4(float* m, int J) {
  float* __restrict mx = m;
  float* __restrict my = m + J;
  float* __restrict mz = m + 2 * J;
  float* __restrict mw = m + 3 * J;
  for (int j = 0; j < J; ++j) {
    const float x = mx[j], y = my[j], z = mz[j], w = mw[j];
    const float n = std::sqrt(x * x + y * y + z * z + w * w);
    const bool ok = n > 1e-12f;
    const float d = ok ? n : 1.0f;
    const float qx = x / d, qy = y / d, qz = z / d, qw = w / d;
    mx[j] = ok ? qx : 0.0f;
    my[j] = ok ? qy : 0.0f;
    mz[j] = ok ? qz : 0.0f;
    mw[j] = ok ? qw : 1.0f;
  }
}

void pose_one(const PoseDims& d, const PoseRig& rig, const PoseInputs& in, const PoseOutputs& out, int64_t c) {
  const int A = d.A, K = A + 1, J = d.J, S = 2 * K;
  const int64_t R = d.C * d.Fmax;
  const float dt = *in.dt;
  // --- sample: weights, speeds, the frames of each clip (the slots', then the neutral's)
  const int32_t nid = *rig.neutral > 0 ? *rig.neutral : 0;
  const bool has_neutral = *rig.neutral >= 0;
  int32_t ids[POSE_MAX_K];
  float taus[POSE_MAX_K], w[POSE_MAX_K], f[POSE_MAX_K], speed[POSE_MAX_K];
  int64_t row0[POSE_MAX_K], row1[POSE_MAX_K];
  float total = 0.0f;
  for (int k = 0; k < K; ++k) {
    if (k < A) {
      int32_t cl = in.clip[c * A + k];
      ids[k] = cl > 0 ? cl : 0;
      taus[k] = in.motion_time[c * A + k];
      w[k] = cl >= 0 ? in.weight[c * A + k] : 0.0f;
    } else {
      ids[k] = nid;
      taus[k] = in.neutral_time[c];
      w[k] = has_neutral ? in.neutral_weight[c] : 0.0f;
    }
    w[k] = max_(w[k], 0.0f);
    total = total + w[k];
  }
  for (int k = 0; k < K; ++k) {
    float fallback = (k == A && has_neutral) ? 1.0f : 0.0f;
    w[k] = total > 0.0f ? w[k] / total : fallback;
  }
  const bool started = in.started[c];
  for (int k = 0; k < K; ++k) {
    const int64_t cid = clampi(ids[k], 0, d.C - 1);
    const int32_t n = rig.num_frames[cid];
    const float nf = static_cast<float>(n), fps = rig.fps[cid];
    const bool cyc = rig.cyclic[cid];
    // _speeds
    const float period = cyc ? nf / fps : std::numeric_limits<float>::infinity();
    int32_t prev_id;
    float prev_tau;
    bool same;
    if (k < A) {
      prev_id = in.prev_clip[c * A + k];
      prev_tau = in.prev_tau[c * A + k];
      same = started && prev_id >= 0;
    } else {
      prev_id = nid;
      prev_tau = in.prev_neutral_time[c];
      same = started && has_neutral;
    }
    same = same && ids[k] == prev_id;
    float dtau = taus[k] - prev_tau;
    if (same && dtau < -0.5f * period) dtau = dtau + period;
    speed[k] = clip_(same ? dtau / dt : in.rate[c], 0.0f, 10.0f);
    // frame_weights
    const float u = taus[k] * fps;
    int32_t i0, i1;
    float fr;
    if (cyc) {
      const float uc = mod_(u, nf);
      const int32_t c0 = floor_i(uc) < n - 1 ? floor_i(uc) : n - 1;
      i0 = c0;
      i1 = c0 + 1 >= n ? 0 : c0 + 1;
      fr = clip_(uc - static_cast<float>(c0), 0.0f, 1.0f);
    } else {
      const float un = clip_(u, 0.0f, max_(nf - 1.0f, 0.0f));
      const int32_t top = n - 2 > 0 ? n - 2 : 0;
      const int32_t k0 = floor_i(un) < top ? floor_i(un) : top;
      i0 = k0;
      i1 = k0 + 1 < n - 1 ? k0 + 1 : n - 1;
      fr = clip_(un - static_cast<float>(k0), 0.0f, 1.0f);
    }
    f[k] = fr;
    row0[k] = clampi(static_cast<int64_t>(ids[k]) * d.Fmax + i0, 0, R - 1);
    row1[k] = clampi(static_cast<int64_t>(ids[k]) * d.Fmax + i1, 0, R - 1);
  }
  // The 2K samples: each clip's first frames (weights w (1 - f)), then its second (w f).
  float ws[2 * POSE_MAX_K];
  const float* qs[2 * POSE_MAX_K];
  for (int k = 0; k < K; ++k) {
    ws[k] = w[k] * (1.0f - f[k]);
    ws[K + k] = w[k] * f[k];
    qs[k] = rig.table + row0[k] * 8 * J;
    qs[K + k] = rig.table + row0[k] * 8 * J + 4 * J;
  }
  int best = 0;
  for (int s = 1; s < S; ++s)
    if (ws[s] > ws[best] || (isnan_(ws[s]) && !isnan_(ws[best]))) best = s;
  const float* ref = rig.table + (best < K ? row0[best] : row1[best - K]) * 8 * J;  // frame 0 of its row
  // --- blend: the hemisphere-aligned weighted sum, normalized, then `refine` power steps
  float m[4 * POSE_MAX_J], acc[4 * POSE_MAX_J];
  for (int i = 0; i < 4 * J; ++i) m[i] = 0.0f;
  for (int s = 0; s < S; ++s) {
    const float wv = ws[s];
    if (wv == 0.0f) continue;
    const float* q = qs[s];
    for (int j = 0; j < J; ++j) {
      float dot = q[j] * ref[j] + q[J + j] * ref[J + j] + q[2 * J + j] * ref[2 * J + j] + q[3 * J + j] * ref[3 * J + j];
      float g = dot < 0.0f ? -wv : wv;
      m[j] = m[j] + g * q[j];
      m[J + j] = m[J + j] + g * q[J + j];
      m[2 * J + j] = m[2 * J + j] + g * q[2 * J + j];
      m[3 * J + j] = m[3 * J + j] + g * q[3 * J + j];
    }
  }
  normalize4(m, J);
  for (int it = 0; it < d.refine; ++it) {
    for (int i = 0; i < 4 * J; ++i) acc[i] = 0.0f;
    for (int s = 0; s < S; ++s) {
      const float wv = ws[s];
      if (wv == 0.0f) continue;
      const float* q = qs[s];
      for (int j = 0; j < J; ++j) {
        float g = (q[j] * m[j] + q[J + j] * m[J + j] + q[2 * J + j] * m[2 * J + j] + q[3 * J + j] * m[3 * J + j]) * wv;
        acc[j] = acc[j] + g * q[j];
        acc[J + j] = acc[J + j] + g * q[J + j];
        acc[2 * J + j] = acc[2 * J + j] + g * q[2 * J + j];
        acc[3 * J + j] = acc[3 * J + j] + g * q[3 * J + j];
      }
    }
    normalize4(acc, J);
    for (int i = 0; i < 4 * J; ++i) m[i] = acc[i];
  }
  // --- root: blended height, velocity and turn (each clip's at its speed); integration
  float height = 0.0f, vx = 0.0f, vz = 0.0f, turn = 0.0f;
  for (int k = 0; k < K; ++k) {
    const float* rt = rig.root_table + row0[k] * 8;
    float ch[4];
    for (int i = 0; i < 4; ++i) ch[i] = rt[i] + f[k] * (rt[4 + i] - rt[i]);
    const float wk = w[k] * speed[k];
    height = height + w[k] * ch[0];
    vx = vx + wk * ch[1];
    vz = vz + wk * ch[2];
    turn = turn + wk * ch[3];
  }
  const float scale = in.scale[c];
  const float x0 = d.given ? in.given_xz[2 * c] : in.root_xz[2 * c];
  const float z0 = d.given ? in.given_xz[2 * c + 1] : in.root_xz[2 * c + 1];
  const float th = d.given ? in.given_heading[c] : in.heading[c];
  {
    const float mid = th + 0.5f * turn * dt;
    const float cm = std::cos(mid), sm = std::sin(mid);
    const float sdt = scale * dt;
    out.next_xz[2 * c] = x0 + (vx * cm + vz * sm) * sdt;
    out.next_xz[2 * c + 1] = z0 + (vz * cm - vx * sm) * sdt;
    out.next_heading[c] = mod_(th + turn * dt + kPi, kTwoPi) - kPi;
  }
  // --- FK in depth order (a joint's parent comes first; other roots keep their rest place)
  float wq[4 * POSE_MAX_J], wp[3 * POSE_MAX_J];
  const float h = 0.5f * th;
  const Quat yaw{0.0f, std::sin(h), 0.0f, std::cos(h)};
  const Quat root_q = qmul(yaw, Quat{m[0], m[J], m[2 * J], m[3 * J]});
  const float* off = rig.offsets;
  for (int j = 0; j < J; ++j) {
    const int32_t p = rig.parent[j];
    const float ox = off[j] * scale, oy = off[J + j] * scale, oz = off[2 * J + j] * scale;
    Quat q;
    float pos[3];
    if (j == 0) {
      q = root_q;
      pos[0] = x0, pos[1] = height * scale, pos[2] = z0;
    } else if (p < 0) {
      q = Quat{m[j], m[J + j], m[2 * J + j], m[3 * J + j]};
      pos[0] = ox, pos[1] = oy, pos[2] = oz;
    } else {
      const Quat pq{wq[p], wq[J + p], wq[2 * J + p], wq[3 * J + p]};
      q = qmul(pq, Quat{m[j], m[J + j], m[2 * J + j], m[3 * J + j]});
      float r[3];
      qrot(pq, ox, oy, oz, r);
      pos[0] = wp[p] + r[0], pos[1] = wp[J + p] + r[1], pos[2] = wp[2 * J + p] + r[2];
    }
    wq[j] = q.x, wq[J + j] = q.y, wq[2 * J + j] = q.z, wq[3 * J + j] = q.w;
    wp[j] = pos[0], wp[J + j] = pos[1], wp[2 * J + j] = pos[2];
  }
  // --- output: the skeleton's joint order; the root's rotation in the world
  float* P = out.positions + c * J * 3;
  float* Rq = out.rotations + c * J * 4;
  float* O = out.orientations + c * J * 9;
  for (int j = 0; j < J; ++j) {
    const int32_t dj = rig.unorder[j];
    P[3 * j] = wp[dj], P[3 * j + 1] = wp[J + dj], P[3 * j + 2] = wp[2 * J + dj];
    if (dj == 0) {
      Rq[4 * j] = root_q.x, Rq[4 * j + 1] = root_q.y, Rq[4 * j + 2] = root_q.z, Rq[4 * j + 3] = root_q.w;
    } else {
      Rq[4 * j] = m[dj], Rq[4 * j + 1] = m[J + dj], Rq[4 * j + 2] = m[2 * J + dj], Rq[4 * j + 3] = m[3 * J + dj];
    }
    // _matrices
    const float x = wq[dj], y = wq[J + dj], z = wq[2 * J + dj], ww = wq[3 * J + dj];
    const float xx = x * x, yy = y * y, zz = z * z, xy = x * y, xz = x * z, yz = y * z;
    const float wx = ww * x, wy = ww * y, wz = ww * z;
    float* o = O + 9 * j;
    o[0] = 1.0f - 2.0f * (yy + zz), o[1] = 2.0f * (xy - wz), o[2] = 2.0f * (xz + wy);
    o[3] = 2.0f * (xy + wz), o[4] = 1.0f - 2.0f * (xx + zz), o[5] = 2.0f * (yz - wx);
    o[6] = 2.0f * (xz - wy), o[7] = 2.0f * (yz + wx), o[8] = 1.0f - 2.0f * (xx + yy);
  }
}

}  // namespace

void pose_range(const PoseDims& d, const PoseRig& rig, const PoseInputs& in, const PoseOutputs& out,
                int64_t n0, int64_t n1) {
  for (int64_t c = n0; c < n1; ++c) pose_one(d, rig, in, out, c);
}

}  // namespace cs
