// The crowd frame compiled for the CPU: the types shared by the engine (engine.cc)
// and its entry points (ffi.cc: the XLA FFI custom call, and a plain C entry for ctypes).
//
// Every array is one of the crowd's JAX buffers, in place: a block of the stored state
// (crowdsync/_engine/state.py's CrowdState, ``[N, width]``), a field of the commands, the library
// or the frame outputs, row-major with the characters first (``[N]``, ``[N, A]``,
// ``[N, A, K]``, ``[N, A, 2]``). ``bool`` is one byte (XLA's PRED).
//
// The arithmetic is the XLA engine's, operation for operation, in float32, including how
// XLA:CPU rounds it (the fused multiply-adds and reciprocals it makes are written out in
// engine.cc; the build has -ffp-contract=off and no -ffast-math, so nothing else is
// reordered): the two paths agree bit for bit on the tests' random traffic.
#pragma once

#include <cstdint>

// The codes and limits (MAX_A, MAX_K, MAX_CROSSINGS, AGE_MAX, the SlotStatus, PhaseCode,
// Entry, Footstep and Anomaly enums, and CS_CONSTANTS, their list) are not written here:
// the build generates codes.h from the Python codes (crowdsync/_engine/codes.py,
// algebra.Phase, state.py, fast/__init__.py's codes_header()) into its work folder, and
// the loader checks the library's cs_constants() against Python before using it.
#include "codes.h"

namespace cs {

// X(name, C type, per-character shape) in the order the Python side passes the buffers
// (crowdsync/_engine/fast/__init__.py checks it against cs_layout() at load).
// The state's blocks, characters first ([N, width]: one character's fields contiguous in
// each block), as crowdsync/_engine/state.py's STORAGE packs them: X(block, element type, "").
#define CS_STATE_BLOCKS(X)                                                                  \
  X(hot, float, "") X(cold, float, "") X(ints, int32_t, "") X(rows, int16_t, "")            \
  X(codes, uint8_t, "") X(alive, bool, "")

// The state's fields in storage order (crowdsync/_engine/state.py's STORAGE, checked at load):
// F(name, C type as the engine reads it, per-character shape, block). Shape "AB": the
// bits of a bool[A, K], ceil(K / 8) bytes per slot (row r is bit r % 8 of byte r / 8).
#define CS_STATE_FIELDS(F)                                                                  \
  F(priority, float, "A", hot) F(fade_out, float, "A", hot) F(ramp, float, "A", hot)        \
  F(slope, float, "A", hot) F(share, float, "A2", hot) F(t_prev, float, "A", hot)           \
  F(share_prev, float, "A", hot) F(tau0, float, "A", hot) F(seg0, float, "A", hot)          \
  F(dur, float, "2", hot) F(u, float, "", hot) F(u_err, float, "", hot)                     \
  F(neutral_tau, float, "", hot)                                                            \
  F(fade_in, float, "A", cold) F(rem, float, "A", cold)                                     \
  F(clip, int32_t, "A", ints) F(retries, int32_t, "A", ints) F(age, int32_t, "A", ints)     \
  F(elem, int16_t, "AK", rows)                                                              \
  F(status, int8_t, "A", codes) F(entry, int8_t, "A", codes) F(tried, bool, "A", codes)     \
  F(has_prev, bool, "A", codes) F(present, uint8_t, "AB", codes)                            \
  F(adv, uint8_t, "AB", codes) F(released, uint8_t, "AB", codes)                            \
  F(voted, bool, "2", codes) F(clamped, bool, "2", codes) F(support_prev, int8_t, "", codes)

#define CS_COMMAND_FIELDS(X)                                                                \
  X(reset, bool, "") X(stop, bool, "A") X(stop_fade, float, "A") X(start, bool, "A")        \
  X(clip, int32_t, "A") X(priority, float, "A") X(fade_in, float, "A")                      \
  X(fade_out, float, "A") X(entry, int8_t, "A") X(spawn, bool, "") X(despawn, bool, "")

// Library arrays: [C, L], [C, L], [C, L + 1], [C], [C], [C], [], and the clips' tau0 [C].
#define CS_LIBRARY_FIELDS(X)                                                                \
  X(phases, int8_t, "CL") X(durations, float, "CL") X(starts, float, "CL1")                 \
  X(length, int32_t, "C") X(cyclic, bool, "C") X(total, float, "C") X(neutral, int32_t, "") \
  X(clip_tau0, float, "C")

// Parameters (scalars), then the frame's dt (scalar) and rate ([N]).
#define CS_PARAM_FIELDS(X)                                                                  \
  X(idle_step, float, "") X(min_step, float, "") X(max_start_delay, int32_t, "")            \
  X(tension, float, "") X(join_vote, bool, "") X(join_rate, float, "") X(dt, float, "") X(rate, float, "N")

#define CS_FRAME_FIELDS(X)                                                                  \
  X(clip, int32_t, "A") X(motion_time, float, "A") X(weight, float, "A")                    \
  X(activation, float, "A") X(phase, int8_t, "A") X(status, int8_t, "A")                    \
  X(joined, bool, "A") X(dropped, bool, "A") X(neutral, float, "") X(neutral_time, float, "") \
  X(support, int8_t, "") X(rate, float, "") X(footsteps, int8_t, "") X(pending, bool, "")   \
  X(released, bool, "") X(clamped, bool, "") X(overflow, bool, "") X(cut, bool, "")         \
  X(stop_ignored, bool, "") X(rate_clamped, bool, "") X(boundaries, int32_t, "")

#define CS_POINTER(name, T, shape) T* name;

struct State { CS_STATE_BLOCKS(CS_POINTER) };        // in place (the outputs alias the inputs)
struct Commands { CS_COMMAND_FIELDS(CS_POINTER) };
struct Library { CS_LIBRARY_FIELDS(CS_POINTER) };
struct Params { CS_PARAM_FIELDS(CS_POINTER) };
struct Frame { CS_FRAME_FIELDS(CS_POINTER) };

#define CS_ENUM_BLOCK(name, T, shape) B_##name,
enum Block : int { CS_STATE_BLOCKS(CS_ENUM_BLOCK) kBlocks };
#define CS_ENUM_FIELD(name, T, shape, block) F_##name,
enum StateField : int { CS_STATE_FIELDS(CS_ENUM_FIELD) kFields };

// Where each field sits: its block's width and its offset in the block (elements).
struct Layout {
  int64_t width[kBlocks];
  int64_t offset[kFields];
};
Layout make_layout(int A, int K);

struct Dims {
  int64_t N;  // characters (the crowd's columns)
  int A;      // action slots
  int K;      // window rows (window + 1)
  int C;      // library capacity (clips)
  int L;      // padded sequence length
};

// Recording (crowdsync.synchronize's timelines): the fields only a recording state carries
// (crowdsync/_engine/state.py's CharState, "recording only"; per character, characters
// first: [N], [N, A], [N, A, K], [N, A, 2], [N, K]) and each frame's step records
// (StepRecord, [N, R] and [N, R, A] with R = MAX_CROSSINGS + 1 rows), in those classes'
// field order (the loader checks it against them).
#define CS_RECORD_STATE_FIELDS(X)                                                           \
  X(planned, bool, "AK") X(vote, float, "A2") X(w_start, float, "A") X(a_start, float, "A") \
  X(fresh, bool, "A") X(join_offset, float, "A") X(join_failed, int32_t, "A")               \
  X(plan_cand, int8_t, "AK") X(plan_rule, int8_t, "K") X(plan_x, int8_t, "K")

#define CS_RECORD_FIELDS(X)                                                                 \
  X(valid, bool, "") X(offset, float, "") X(duration, float, "") X(cut, bool, "")           \
  X(reset, bool, "") X(clamped, bool, "") X(voted, bool, "") X(support, int8_t, "")         \
  X(present, bool, "A") X(adv, bool, "A") X(released, bool, "A") X(planned, bool, "A")      \
  X(clip, int32_t, "A") X(elem, int32_t, "A") X(phase, int8_t, "A") X(tau0, float, "A")     \
  X(seg0, float, "A") X(share, float, "A") X(vote, float, "A") X(weight, float, "A")        \
  X(activation, float, "A") X(fresh, bool, "A") X(priority, float, "A") X(rule, int8_t, "") \
  X(constraint, int8_t, "") X(candidate, int8_t, "A")

struct RecordState { CS_RECORD_STATE_FIELDS(CS_POINTER) };
struct Records { CS_RECORD_FIELDS(CS_POINTER) };

// One frame for characters [n0, n1): the population (spawn, despawn, dead columns), then
// per live character the full frame step (commands or a step boundary this frame) or the
// quiet step, exactly as crowdsync/_engine/population.py's frame() with the default buffer.
void frame_range(const Dims& d, const Library& lib, const Params& prm, State& s,
                 const Commands& cmd, Frame& out, int64_t n0, int64_t n1);

// frame_range with recording: every live character takes the full frame step (as the XLA
// engine's recording frame), its recording fields are kept in ``rs`` and the steps that
// ended this frame are written to ``rec`` (rows past the frame's last are zero, invalid).
void frame_range_record(const Dims& d, const Library& lib, const Params& prm, State& s,
                        const Commands& cmd, Frame& out, RecordState& rs, Records& rec, int64_t n0,
                        int64_t n1);

// The record of each character's current step as it stands (boundary.step_record with
// duration u), into row 0 of ``rec`` (``rec`` then has R = 1 row).
void current_record(const Dims& d, const Library& lib, State& s, RecordState& rs, Records& rec);

}  // namespace cs
