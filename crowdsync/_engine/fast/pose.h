// The pose stage of a crowd frame compiled for the CPU (pose.cc): crowdsync/pose/_rigpose.py's
// batch-first kernel (_pose_crowd with slerp=False) fused per character: the sampling (each
// slot's clip and the neutral clip at their motion times, two frames each), the quaternion
// blend with its refinement steps, the root (blended height, speeds, integration) and FK on
// depth levels, written straight into the RigPose buffers in the skeleton's joint order.
//
// Every array is one of the pose call's JAX buffers, row-major with the characters first.
#pragma once

#include <cstdint>

// MAX_A (slots) and POSE_MAX_J (joints at most: the per-character scratch is sized by it) are
// generated from the Python side into codes.h (fast/__init__.py's codes_header()).
#include "codes.h"

namespace cs {

constexpr int POSE_MAX_K = MAX_A + 1;  // clips sampled per character at most (the slots and the neutral)

// X(name, C type) in the order the Python side passes the inputs (cs_pose_layout()).
#define CS_POSE_RIG(X)                                                                      \
  X(table, float) X(root_table, float) X(num_frames, int32_t) X(fps, float) X(cyclic, bool) \
  X(neutral, int32_t) X(offsets, float) X(parent, int32_t) X(unorder, int32_t)
#define CS_POSE_INPUTS(X)                                                                   \
  X(root_xz, float) X(heading, float) X(prev_clip, int32_t) X(prev_tau, float)              \
  X(prev_neutral_time, float) X(started, bool) X(clip, int32_t) X(motion_time, float)       \
  X(weight, float) X(neutral_weight, float) X(neutral_time, float) X(rate, float)           \
  X(dt, float) X(scale, float) X(given_xz, float) X(given_heading, float)
#define CS_POSE_OUTPUTS(X)                                                                  \
  X(positions, float) X(rotations, float) X(orientations, float) X(next_xz, float)         \
  X(next_heading, float)

#define CS_POSE_POINTER(name, T) const T* name;
#define CS_POSE_OUT_POINTER(name, T) T* name;

// table [R, 2, 4, J]: each (clip, frame) row holds the frame and the next one the
// interpolation reads, components first, joints in depth order; root_table [R, 2, 4]
// (height, velocity x, z, heading rate); num_frames, fps, cyclic [C]; neutral [] (-1:
// none); offsets [3, J] (depth order, leg lengths); parent [J] (each joint's parent in depth
// order, -1 for the roots; parents come first); unorder [J] (skeleton joint -> depth index).
struct PoseRig { CS_POSE_RIG(CS_POSE_POINTER) };
// root_xz [N, 2], heading [N], prev_clip / prev_tau [N, A], prev_neutral_time, started [N]
// (the PoseState); clip / motion_time / weight [N, A], neutral_weight, neutral_time, rate [N]
// (the Frame); dt []; scale, given_heading [N], given_xz [N, 2].
struct PoseInputs { CS_POSE_INPUTS(CS_POSE_POINTER) };
// positions [N, J, 3], rotations [N, J, 4], orientations [N, J, 3, 3] (skeleton order),
// next_xz [N, 2], next_heading [N] (the integrated root for the next frame).
struct PoseOutputs { CS_POSE_OUTPUTS(CS_POSE_OUT_POINTER) };

struct PoseDims {
  int64_t N;     // characters
  int A;         // action slots
  int J;         // joints
  int64_t C;     // clips (rows of the library)
  int64_t Fmax;  // frames per clip in the table (R = C * Fmax rows)
  int refine;    // Markley power steps of the blend
  bool given;    // the root placed at given_xz / given_heading (else the state's)
};

// Poses characters [n0, n1).
void pose_range(const PoseDims& d, const PoseRig& rig, const PoseInputs& in, const PoseOutputs& out,
                int64_t n0, int64_t n1);

}  // namespace cs
