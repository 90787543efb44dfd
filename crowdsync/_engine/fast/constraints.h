// The support-constraint stage of a posed crowd compiled for the CPU (constraints.cc): a
// transcription of crowdsync/pose/_constraints.py's per-character _step (the locks, the
// support-anchored root, the hips, the knee damping and the two-bone leg IK of _ik.py) for
// a given support per character, the whole crowd in one call (the support itself, where
// contacts detected on the pose join it, stays in JAX).
//
// Every array is one of the constraint call's JAX buffers, row-major with the characters first.
#pragma once

#include <cstdint>

// The phase codes (DS, RS, LS, FL) and POSE_MAX_J are generated from the Python side into
// codes.h (fast/__init__.py's codes_header()).
#include "codes.h"

namespace cs {

// X(name, C type) in the order the Python side passes the buffers (cs_constraints_layout()).
// The state: ConstraintState's fields, in its order (read from the inputs, written to the outputs).
#define CS_CONS_STATE(X)                                                                       \
  X(offset, float) X(weight, float) X(planted, bool) X(held, float) X(lock_yaw, float)         \
  X(roll, float) X(heel_min, float) X(low_min, float) X(prev_feet, float) X(drop, float)
// The other inputs: the blended pose, the support, the leg lengths, dt, the parameters
// (CS_CONS_PARAMS's order) and the legs' joints.
#define CS_CONS_INPUTS(X)                                                                      \
  X(positions, float) X(support, int8_t) X(scale, float) X(dt, float) X(params, float)         \
  X(legs, int32_t)
// The outputs after the new state: the constrained pose and the report's own fields (its
// holding, roll, offset, support and drop are the state's and the support).
#define CS_CONS_OUTPUTS(X)                                                                     \
  X(out, float) X(report_weight, float) X(report_planted, bool) X(target, float) X(miss, float) \
  X(stretch, float) X(released, bool) X(release_gap, float)
// ConstraintParams' fields, in its order: the params buffer's floats.
#define CS_CONS_PARAMS(X)                                                                      \
  X(ease_in) X(ease_out) X(max_stretch) X(heel_rise) X(lift_height) X(restore_time)            \
  X(restore_speed) X(restore_speed_held) X(max_drift) X(root_tolerance) X(slack)               \
  X(follow_speed) X(hip_drop) X(hip_reach) X(hip_speed) X(knee_soft) X(knee_straight)           \
  X(settle_height) X(contact_height) X(contact_speed) X(floor)

#define CS_CONS_IN_POINTER(name, T) const T* name;
#define CS_CONS_OUT_POINTER(name, T) T* name;
#define CS_CONS_PARAM_FIELD(name) float name;

// offset [N, 3], weight / lock_yaw / roll / heel_min / low_min [N, 2], planted bool[N, 2],
// held [N, 2, 2, 2] (side, ankle / toe, xz), prev_feet [N, 2, 2, 3], drop [N].
struct ConsStateIn { CS_CONS_STATE(CS_CONS_IN_POINTER) };
struct ConsStateOut { CS_CONS_STATE(CS_CONS_OUT_POINTER) };
// positions [N, J, 3], support int8[N], scale [N], dt [], params [CS_CONS_PARAMS count],
// legs int32[8 + 2 P]: hip, knee, ankle, toe (left, right each), then each side's P foot
// joints (LegJoints.foot).
struct ConsInputs { CS_CONS_INPUTS(CS_CONS_IN_POINTER) };
// out [N, J, 3]; report_weight (the smoothstep's), miss, stretch, release_gap [N, 2];
// report_planted, released bool[N, 2]; target [N, 2, 3].
struct ConsOutputs { CS_CONS_OUTPUTS(CS_CONS_OUT_POINTER) };
struct ConsParams {
  CS_CONS_PARAMS(CS_CONS_PARAM_FIELD)
  float restore_k;  // derived (constraints_range): 1 - exp(-dt / max(restore_time, 1e-6))
};

constexpr int CONS_MAX_FOOT = POSE_MAX_J;  // joints per foot at most (the scratch's size)

struct ConsLegs {
  int32_t hip[2], knee[2], ankle[2], toe[2];
  int P;                // joints per foot (at least 2: the ankle, then the toe or the next)
  const int32_t* foot;  // [2, P]
};

struct ConsDims {
  int64_t N;  // characters
  int J;      // joints
};

// Constrains characters [n0, n1).
void constraints_range(const ConsDims& d, const ConsLegs& legs, const ConsParams& prm, const ConsStateIn& s,
                       const ConsInputs& in, const ConsStateOut& ns, const ConsOutputs& out, int64_t n0, int64_t n1);

}  // namespace cs
