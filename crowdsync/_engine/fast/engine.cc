// The crowd frame for one character, compiled for the CPU: a transcription of the XLA
// engine (crowdsync/_engine/population.py frame(), _engine.py, _commands.py, _advance.py,
// _boundary.py, _evaluate.py, _planner.py, _weights.py, _warp.py's step kernel,
// _algebra._combine_jnp), operation for operation in float32.
//
// Reading guide: one function per JAX function, named the same, in the stage order of a
// frame: population (frame_range) -> apply_commands -> advance (boundary inside) ->
// evaluate / _finish; the building blocks (float semantics, library lookups, the warp,
// the weights, the planner) come first. Every function works on one character (``Char``,
// a view of its slice of the crowd's buffers, updated in place) with fixed-size stack
// scratch (MAX_A, MAX_K): no allocation, no exceptions, no recursion. The exception is
// the quiet step's second form, quiet_lanes (after _dead_frame): frame_range takes the
// quiet characters (no command, no boundary: most of a frame's) eight at a time through
// it, one character per SIMD lane, with quiet_step's operations in quiet_step's order.
//
// What a transcription has to get right (the JAX code's semantics that are not C's):
//  * jnp.maximum / jnp.minimum propagate NaN (XLA's max/min), unlike fmaxf / fminf; so
//    jnp.clip(x, lo, hi) = fmin_(fmax_(x, lo), hi) is NaN for a NaN x.
//  * jnp.where computes both sides and selects. Where a side is only *selected* for some
//    slots, computing it only there is the same (the unselected value never reaches an
//    output); every such shortcut below is marked "(select)".
//  * jnp.mod on floats is fmodf with the sign fixed to the divisor's (r += y when r != 0
//    and the signs differ); integer % is floor-mod (its operands here are >= 0).
//  * Sums over the slot axis are written out left to right in the JAX code (_add), as
//    are the products of layered_weights; the C++ below keeps each expression's order,
//    and the build has -ffp-contract=off, so the rounding is the same, except where XLA
//    itself rounds otherwise (the last point).
//  * jnp.take(mode="clip") and the planner's bounded indices clamp every index.
//  * jnp.argmax is the first index among the maxima (NaN counts as the maximum);
//    _planner.stable_order(-age) orders by age descending, ties to the lower slot;
//    stable_order(-priority) by priority descending, ties to the lower slot (a stable
//    argsort: -0 == +0, NaN last).
//  * _plan_row's rule 2 with no foot candidate takes ``pc[0]`` as the constraint
//    (argmax of all -inf is 0): RS + LS - pc[0] is then a code that may hold nobody (or FL).
//  * A reset keeps ``alive``; a despawned character's full step is discarded (fresh state,
//    dead frame with ``dropped`` = the slots that were PENDING before the frame).
//  * The quiet step reports last frame's support (support_prev) and no footstep; it does
//    not write support_prev.
//  * XLA:CPU's rounding is not the JAX expressions' one for one: (1) it would contract a
//    product feeding an add into an FMA, differently per fusion, which crowdsync's XLA
//    flags prevent (see "No fused multiply-adds" below); (2) XLA's algebraic simplifier rewrites a
//    division by a broadcast scalar as a multiplication by its reciprocal (_played's
//    seg0 / D_c); (3) it folds x + 0 and x - 0 (the Hermite's y0 = 0). Without these the
//    two paths drift apart by ulps that grow (a cap (total - tau) / fade_out of a 0.05 s
//    fade multiplies an ulp of tau by 20) and flip step-boundary comparisons; with them
//    the fast path is bit-identical to the XLA engine on the tests' random traffic.
#include "engine.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <string_view>

namespace cs {
namespace {

// --- float32 as XLA computes it -----------------------------------------------------------

inline bool isnan_(float x) { return x != x; }

// jnp.maximum: NaN if either is NaN (+0 over -0, as llvm.maximum).
inline float fmax_(float a, float b) {
  if (isnan_(a)) return a;
  if (isnan_(b)) return b;
  if (a == b) return std::signbit(a) ? b : a;
  return a > b ? a : b;
}

// jnp.minimum: NaN if either is NaN (-0 under +0).
inline float fmin_(float a, float b) {
  if (isnan_(a)) return a;
  if (isnan_(b)) return b;
  if (a == b) return std::signbit(a) ? a : b;
  return a < b ? a : b;
}

// jnp.clip(x, lo, hi) = minimum(maximum(x, lo), hi).
inline float clip_(float x, float lo, float hi) { return fmin_(fmax_(x, lo), hi); }

// jnp.mod for floats (jnp.remainder): fmod, then the sign of the divisor.
inline float mod_(float x, float y) {
  float r = fmodf(x, y);
  if (r != 0.0f && ((r < 0.0f) != (y < 0.0f))) r = r + y;
  return r;
}

// No fused multiply-adds, here or in XLA. XLA:CPU compiles with LLVM's FMA contraction on
// (AllowFPOpFusion::Fast), so on a CPU with FMA it fuses a product whose only use is an
// add into one FMA, and which products it fuses depends on how it split the computation
// into fusions, which depends on the shapes (slots, window, library): no other engine can
// follow that. crowdsync caps XLA:CPU at AVX (crowdsync/_xla.py: --xla_cpu_max_isa=AVX,
// no FMA instructions), the build has -ffp-contract=off and no -mfma, so both engines
// round every product and every sum on its own, in the JAX expressions' order
// (tests/test_fast_engine.py checks that jit(a * b + c) rounds twice).

inline int32_t clampi(int32_t x, int32_t lo, int32_t hi) { return x < lo ? lo : (x > hi ? hi : x); }

// Floor modulo of JAX's integer % (the operands here are >= 0, so C's % agrees; kept general).
inline int32_t floormod(int32_t a, int32_t b) {
  int32_t r = a % b;
  if (r != 0 && ((r < 0) != (b < 0))) r += b;
  return r;
}

// jnp.argmax over floats: the first maximum, NaN the largest.
inline bool argmax_beats(float v, float best) { return v > best || (isnan_(v) && !isnan_(best)); }

// --- the library (shared, read only) --------------------------------------------------------

struct Lib {
  const Library& l;
  int C, L;
  int32_t c(int32_t clip) const { return clampi(clip, 0, C - 1); }
  // _planner.clip_info
  int32_t length(int32_t clip) const { return l.length[c(clip)]; }
  bool cyclic(int32_t clip) const { return l.cyclic[c(clip)]; }
  float total(int32_t clip) const { return l.total[c(clip)]; }
  // _planner.phase_at: the bounded element's phase (the index clamped into the row).
  int8_t phase_at(int32_t clip, int32_t e) const {
    return l.phases[static_cast<int64_t>(c(clip)) * L + clampi(e, 0, L - 1)];
  }
  // _planner.duration_at: 0 past the end of a non-cyclic clip.
  float duration_at(int32_t clip, int32_t e, int32_t n, bool cyclic) const {
    float d = l.durations[static_cast<int64_t>(c(clip)) * L + clampi(e, 0, L - 1)];
    return (cyclic || e < n) ? d : 0.0f;
  }
  // _planner.start_at (starts is [C, L + 1]).
  float start_at(int32_t clip, int32_t e) const {
    return l.starts[static_cast<int64_t>(c(clip)) * (L + 1) + clampi(e, 0, L)];
  }
  float clip_tau0(int32_t clip) const { return l.clip_tau0[c(clip)]; }
};

// Everything one character's step reads besides its own state.
struct Ctx {
  Lib lib;
  int A, K;
  float idle_step, min_step, tension, dt;
  int32_t max_start_delay;
  bool join_vote;
  float join_rate;
};

// --- one character's views -------------------------------------------------------------------

// A bit of the window's flags (present, adv, released): reads as a bool, assigns one.
struct BitRef {
  uint8_t* p;
  uint8_t m;
  operator bool() const { return (*p & m) != 0; }
  BitRef& operator=(bool v) {
    *p = v ? static_cast<uint8_t>(*p | m) : static_cast<uint8_t>(*p & ~m);
    return *this;
  }
  BitRef& operator=(const BitRef& o) { return *this = static_cast<bool>(o); }
};

constexpr int kBlockOf[] = {
#define CS_BLOCK_OF(name, T, shape, block) B_##block,
    CS_STATE_FIELDS(CS_BLOCK_OF)
#undef CS_BLOCK_OF
};

// Field f of character n (the block's row n, at the field's offset).
template <class T> inline T* field_at(const State& s, const Layout& L, int f, int64_t n) {
  const int64_t i = n * L.width[kBlockOf[f]] + L.offset[f];
  switch (kBlockOf[f]) {
    case B_hot: return reinterpret_cast<T*>(s.hot + i);
    case B_cold: return reinterpret_cast<T*>(s.cold + i);
    case B_ints: return reinterpret_cast<T*>(s.ints + i);
    case B_rows: return reinterpret_cast<T*>(s.rows + i);
    default: return reinterpret_cast<T*>(s.codes + i);
  }
}

struct RC;

// Character n's fields in the state's blocks (written in place).
struct Char {
  int A, K, KB;
#define CS_MEMBER(name, T, shape, block) T* name##_;
  CS_STATE_FIELDS(CS_MEMBER)
#undef CS_MEMBER
  int8_t* status; int32_t* clip; float* priority; float* fade_in; float* fade_out; int8_t* entry;
  float* ramp; float* slope; bool* tried; int32_t* retries; int32_t* age;
  float* dur; bool* voted; bool* clamped;
  float* t_prev; float* share_prev; bool* has_prev; float* rem; float* tau0; float* seg0;
  float& u; float& u_err; float& neutral_tau; int8_t& support_prev; bool& alive;
  RC* rec = nullptr;  // recording only: its recording fields and the frame's step records

  Char(State& s, const Layout& L, const Dims& d, int64_t n)
      : A(d.A), K(d.K), KB((d.K + 7) / 8),
#define CS_INIT(name, T, shape, block) name##_(field_at<T>(s, L, F_##name, n)),
        CS_STATE_FIELDS(CS_INIT)
#undef CS_INIT
        status(status_), clip(clip_), priority(priority_), fade_in(fade_in_), fade_out(fade_out_),
        entry(entry_), ramp(ramp_), slope(slope_), tried(tried_), retries(retries_), age(age_),
        dur(dur_), voted(voted_), clamped(clamped_), t_prev(t_prev_), share_prev(share_prev_),
        has_prev(has_prev_), rem(rem_), tau0(tau0_), seg0(seg0_),
        u(*u_), u_err(*u_err_), neutral_tau(*neutral_tau_), support_prev(*support_prev_), alive(s.alive[n]) {}

  int16_t& elem(int i, int r) const { return elem_[i * K + r]; }
  BitRef present(int i, int r) const { return bit(present_, i, r); }
  BitRef adv(int i, int r) const { return bit(adv_, i, r); }
  BitRef released(int i, int r) const { return bit(released_, i, r); }
  float& share(int i, int j) const { return share_[i * 2 + j]; }

 private:
  BitRef bit(uint8_t* p, int i, int r) const {
    return BitRef{p + i * KB + r / 8, static_cast<uint8_t>(1u << (r % 8))};
  }
};

// Character n's commands.
struct Cmd {
  bool reset;  // reset | spawn
  const bool* stop; const float* stop_fade; const bool* start; const int32_t* clip;
  const float* priority; const float* fade_in; const float* fade_out; const int8_t* entry;
  Cmd(const Commands& c, const Dims& d, int64_t n, bool spawn)
      : reset(c.reset[n] || spawn), stop(c.stop + n * d.A), stop_fade(c.stop_fade + n * d.A),
        start(c.start + n * d.A), clip(c.clip + n * d.A), priority(c.priority + n * d.A),
        fade_in(c.fade_in + n * d.A), fade_out(c.fade_out + n * d.A), entry(c.entry + n * d.A) {}
};

// Character n's frame outputs.
struct Out {
  int32_t* clip; float* motion_time; float* weight; float* activation; int8_t* phase; int8_t* status;
  bool* joined; bool* dropped;
  float& neutral; float& neutral_time; int8_t& support; float& rate; int8_t& footsteps; bool& pending;
  bool& released; bool& clamped; bool& overflow; bool& cut; bool& stop_ignored; bool& rate_clamped;
  int32_t& boundaries;
  Out(Frame& f, const Dims& d, int64_t n)
      : clip(f.clip + n * d.A), motion_time(f.motion_time + n * d.A), weight(f.weight + n * d.A),
        activation(f.activation + n * d.A), phase(f.phase + n * d.A), status(f.status + n * d.A),
        joined(f.joined + n * d.A), dropped(f.dropped + n * d.A),
        neutral(f.neutral[n]), neutral_time(f.neutral_time[n]), support(f.support[n]), rate(f.rate[n]),
        footsteps(f.footsteps[n]), pending(f.pending[n]), released(f.released[n]), clamped(f.clamped[n]),
        overflow(f.overflow[n]), cut(f.cut[n]), stop_ignored(f.stop_ignored[n]),
        rate_clamped(f.rate_clamped[n]), boundaries(f.boundaries[n]) {}
};

// Character n's recording fields (RecordState) and its rows of the frame's step records.
struct RC {
  int A, K, R;
  bool* planned_; float* vote_; float* w_start; float* a_start; bool* fresh; float* join_offset;
  int32_t* join_failed; int8_t* plan_cand_; int8_t* plan_rule; int8_t* plan_x;
  const Records& out;
  int64_t row0;  // the character's first record row
  RC(RecordState& s, const Records& rec, const Dims& d, int64_t n, int rows)
      : A(d.A), K(d.K), R(rows), planned_(s.planned + n * d.A * d.K), vote_(s.vote + n * d.A * 2),
        w_start(s.w_start + n * d.A), a_start(s.a_start + n * d.A), fresh(s.fresh + n * d.A),
        join_offset(s.join_offset + n * d.A), join_failed(s.join_failed + n * d.A),
        plan_cand_(s.plan_cand + n * d.A * d.K), plan_rule(s.plan_rule + n * d.K), plan_x(s.plan_x + n * d.K),
        out(rec), row0(n * rows) {}
  bool& planned(int i, int r) const { return planned_[i * K + r]; }
  float& vote(int i, int j) const { return vote_[i * 2 + j]; }
  int8_t& plan_cand(int i, int r) const { return plan_cand_[i * K + r]; }
  // _state.init_state's recording fields.
  void zeros() const {
    for (int i = 0; i < A; ++i) {
      for (int r = 0; r < K; ++r) planned(i, r) = false, plan_cand(i, r) = 0;
      vote(i, 0) = vote(i, 1) = 0.0f;
      w_start[i] = a_start[i] = join_offset[i] = 0.0f;
      fresh[i] = false;
      join_failed[i] = 0;
    }
    for (int r = 0; r < K; ++r) plan_rule[r] = plan_x[r] = 0;
  }
  // The frame's record rows, empty (invalid, zeros).
  void clear_rows() const {
#define CS_CLEAR_ROWS(name, T, shape) \
    std::fill(out.name + row0 * (*shape ? A : 1), out.name + (row0 + R) * (*shape ? A : 1), T{});
    CS_RECORD_FIELDS(CS_CLEAR_ROWS)
#undef CS_CLEAR_ROWS
  }
};

// _state._Flags
struct Flags {
  bool joined[MAX_A];
  bool dropped[MAX_A];
  bool released, clamped, stop_ignored, cut;
  void zeros(int A) {
    for (int i = 0; i < A; ++i) joined[i] = dropped[i] = false;
    released = clamped = stop_ignored = cut = false;
  }
  void merge(const Flags& o, int A) {
    for (int i = 0; i < A; ++i) {
      joined[i] = joined[i] || o.joined[i];
      dropped[i] = dropped[i] || o.dropped[i];
    }
    released = released || o.released;
    clamped = clamped || o.clamped;
    stop_ignored = stop_ignored || o.stop_ignored;
    cut = cut || o.cut;
  }
};

// _planner.clip_info for every slot: (length, cyclic, total).
struct Info {
  int32_t n[MAX_A];
  bool cyclic[MAX_A];
  float total[MAX_A];
};

void clip_info(const Ctx& x, const Char& c, Info& ci) {
  for (int i = 0; i < x.A; ++i) {
    ci.n[i] = x.lib.length(c.clip[i]);
    ci.cyclic[i] = x.lib.cyclic(c.clip[i]);
    ci.total[i] = x.lib.total(c.clip[i]);
  }
}

// _state.init_state (every field but alive).
void init_state(const Ctx& x, Char& c) {
  for (int i = 0; i < x.A; ++i) {
    c.status[i] = FREE; c.clip[i] = 0; c.priority[i] = 0.0f; c.fade_in[i] = 0.0f; c.fade_out[i] = 0.0f;
    c.entry[i] = ENTRY_FIRST; c.ramp[i] = 0.0f; c.slope[i] = 0.0f; c.tried[i] = false; c.retries[i] = 0; c.age[i] = 0;
    for (int r = 0; r < x.K; ++r) {
      c.elem(i, r) = 0; c.present(i, r) = false; c.adv(i, r) = false; c.released(i, r) = false;
    }
    c.share(i, 0) = 0.0f; c.share(i, 1) = 0.0f;
    c.t_prev[i] = 0.0f; c.share_prev[i] = 0.0f; c.has_prev[i] = false; c.rem[i] = 0.0f;
    c.tau0[i] = 0.0f; c.seg0[i] = 0.0f;
  }
  c.dur[0] = x.idle_step; c.dur[1] = x.idle_step;
  if (c.rec) c.rec->zeros();
  c.voted[0] = c.voted[1] = false;
  c.clamped[0] = c.clamped[1] = false;
  c.u = 0.0f; c.u_err = 0.0f; c.neutral_tau = 0.0f; c.support_prev = DS;
}

// --- the phase algebra (_algebra._combine_jnp, _planner.combine_slots) ----------------------------

// _algebra._combine_jnp: FL if either is FL; else ERR if {a, b} = {RS, LS}; else max.
inline int8_t _combine_jnp(int8_t a, int8_t b) {
  int8_t m = a > b ? a : b;
  bool clash = static_cast<int8_t>(a * b) == RS * LS;  // exactly {RS, LS} (the codes' arithmetic, as JAX)
  int8_t out = clash ? static_cast<int8_t>(ERR) : m;
  return (a == FL || b == FL) ? static_cast<int8_t>(FL) : out;
}

// _planner.combine_slots over the slots: phases where mask, DS elsewhere.
int8_t combine_slots(int A, const int8_t* phases, const bool* mask) {
  bool any_fl = false, any_err = false, any_rs = false, any_ls = false;
  int8_t m = 0;
  for (int i = 0; i < A; ++i) {
    int8_t p = mask[i] ? phases[i] : static_cast<int8_t>(DS);
    any_fl = any_fl || p == FL;
    any_err = any_err || p == ERR;
    any_rs = any_rs || p == RS;
    any_ls = any_ls || p == LS;
    m = (i == 0 || p > m) ? p : m;
  }
  int8_t out = (any_err || (any_rs && any_ls)) ? static_cast<int8_t>(ERR) : m;
  return any_fl ? static_cast<int8_t>(FL) : out;
}

inline bool _joined(int8_t status) { return status == ACTIVE || status == STOPPING || status == LEAVING; }

// --- the planner's indexing (_planner.py) ----------------------------------------------------

// _planner.next_index
inline int32_t next_index(int32_t e, int32_t n, bool cyclic) {
  int32_t safe_n = n > 1 ? n : 1;
  return cyclic ? floormod(e + 1, safe_n) : (e + 1 < n ? e + 1 : n);
}

// _planner.offset_index
inline int32_t offset_index(int32_t e0, int32_t r, int32_t n, bool cyclic) {
  int32_t safe_n = n > 1 ? n : 1;
  return cyclic ? floormod(e0 + r, safe_n) : (e0 + r < n ? e0 + r : n);
}

inline bool past_end(int32_t e, int32_t n, bool cyclic) { return !cyclic && e >= n; }

// _planner.entry_rows: bounded indices of a clip entering at e0, e0 in the first m rows
// (held), then e0 + 1, e0 + 2 ... (m = 1: e0 .. e0 + K - 1).
void entry_rows(const Ctx& x, int32_t clip, int32_t e0, int32_t* rows, int32_t m = 1) {
  int32_t n = x.lib.length(clip);
  bool cyclic = x.lib.cyclic(clip);
  for (int r = 0; r < x.K; ++r) rows[r] = offset_index(e0, r - (m - 1) > 0 ? r - (m - 1) : 0, n, cyclic);
}

// _planner.hold_count: the rows a joiner's entry element is shown in where hold_ok:
// 1 + #{k in 1 .. K-1 : L[e0] > k * (join_rate * dc)}, else 1.
int32_t hold_count(const Ctx& x, int32_t clip, int32_t e0, float dc, bool hold_ok) {
  if (!hold_ok) return 1;
  int32_t n = x.lib.length(clip);
  bool cyclic = x.lib.cyclic(clip);
  float l0 = x.lib.duration_at(clip, e0, n, cyclic);
  float lim = x.join_rate * dc;
  int32_t m = 1;
  for (int k = 1; k < x.K; ++k) m += l0 > static_cast<float>(k) * lim ? 1 : 0;
  return m;
}

// --- the warp (_warp.py's 4-knot step kernel) -------------------------------------------------

// _warp._safe_div: where(ok, num / where(ok, den, 1), 0).
inline float _safe_div(float num, float den, bool ok) { return ok ? num / den : 0.0f; }

// _warp._secant
inline float _secant(float t0, float t1, float y0, float y1, bool present) {
  float dt = t1 - t0;
  return _safe_div(y1 - y0, dt, present && dt > 0.0f);
}

// _warp._cardinal, with its numerator ``dy = y_next - y_prev`` formed by the caller (the
// step kernel's m1 may take it fused, see _warp_now).
inline float _cardinal(float t_prev, float t_next, float dy, float d_left, float d_right, float tension) {
  float span = t_next - t_prev;
  float m = (1.0f - tension) * _safe_div(dy, span, span > 0.0f);
  return clip_(m, 0.0f, 3.0f * fmin_(d_left, d_right));
}

// _warp._hermite (the value only: the derivative is not used by the engine). Only
// called with y0 = 0 (the step kernel's knot 1), which XLA folds (see the return).
inline float _hermite(float t, float t0, float t1, float y0, float y1, float m0, float m1) {
  float dt = t1 - t0;
  bool pos = dt > 0.0f;
  float tc = t < t0 ? t0 : (t > t1 ? t1 : t);
  float s = pos ? (tc - t0) / dt : 1.0f;
  float r = 1.0f - s;
  float h01 = s * s * (3.0f - 2.0f * s);
  float h10 = s * r * r;
  float h11 = -s * s * r;
  // y0 + h01 * (y1 - y0) + dt * (h10 * m0 + h11 * m1) with y0 the constant 0 of the step
  // kernel: XLA folds 0 + x and x - 0, leaving h01 * y1 + dt * (...).
  (void)y0;
  return h01 * y1 + dt * (h10 * m0 + h11 * m1);
}

// _warp._step_kernel: segment [t1, t2] with optional neighbour knots 0 and 3. ``dy20``:
// m1's numerator y2 - y0 (with y0 as selected), when the caller computes it fused.
float _step_kernel(float t0, float t1, float t2, float t3, float y0, float y1, float y2, float y3,
                   bool has_prev, bool has_next, float tension, float u, const float* dy20 = nullptr) {
  t0 = has_prev ? t0 : t1;
  y0 = has_prev ? y0 : y1;
  t3 = has_next ? t3 : t2;
  y3 = has_next ? y3 : y2;
  float d0 = _secant(t0, t1, y0, y1, has_prev);
  float d1 = _secant(t1, t2, y1, y2, true);
  float d2 = _secant(t2, t3, y2, y3, has_next);
  float m1 = has_prev ? _cardinal(t0, t2, dy20 ? *dy20 : y2 - y0, d0, d1, tension) : d1;  // (select)
  float m2 = has_next ? _cardinal(t1, t3, y3 - y1, d1, d2, tension) : d1;                 // (select)
  return _hermite(u, t1, t2, y1, y2, m1, m2);
}

// --- what each slot plays (_evaluate.py) ------------------------------------------------------

// _evaluate._wrap_step: modulo the cycle by conditional steps (cyclic), else held at the end.
inline float _wrap_step(float tau, bool cyclic, float total) {
  float safe = total > 0.0f ? total : 1.0f;
  bool neg = tau < 0.0f;
  float t = neg ? tau + safe : (tau >= safe ? tau - safe : tau);
  t = (!neg && t >= safe) ? t - safe : t;
  return cyclic ? t : fmin_(tau, total);
}

// _evaluate._played (slot i), as XLA computes it: seg0 / safe (safe a per-character
// scalar broadcast over the slots) becomes seg0 * (1 / safe) (XLA's algebraic simplifier
// turns a division by a broadcast into a multiplication by the reciprocal): played =
// share0 * clip(1 - seg0 * r).
inline float _played(const Char& c, int i) {
  float dc = c.dur[0];
  float safe = dc > 0.0f ? dc : 1.0f;
  float r = 1.0f / safe;
  float cl = clip_(-c.seg0[i] * r + 1.0f, 0.0f, 1.0f);
  return c.share(i, 0) * cl;
}

// _evaluate._warp_now (slot i): warped sequence time at step-relative time u.
float _warp_now(const Ctx& x, const Char& c, const Info& ci, int i, float u) {
  float dc = c.dur[0];
  float played = _played(c, i);
  bool has_prev = c.has_prev[i] && (c.seg0[i] <= 0.0f);
  bool has_next = c.present(i, 1) && (c.share(i, 1) > 0.0f);
  float dy20 = played - -c.share_prev[i];
  float rel = _step_kernel(c.t_prev[i], c.seg0[i], dc, dc + c.dur[1], -c.share_prev[i], 0.0f, played,
                           played + c.share(i, 1), has_prev, has_next, x.tension, u, &dy20);
  return _wrap_step(c.tau0[i] + rel, ci.cyclic[i], ci.total[i]);
}

// _weights.activation_cap
inline float activation_cap(float tau, float total, float fade_out, bool cyclic) {
  float left = total - tau;
  float safe_f = fade_out > 0.0f ? fade_out : 1.0f;
  float cap = fade_out > 0.0f ? left / safe_f : (left > 0.0f ? 1.0f : 0.0f);
  cap = clip_(cap, 0.0f, 1.0f);
  return cyclic ? 1.0f : cap;
}

// _evaluate._effective (slot i): min(ramp, cap) and the cap.
inline float _effective(const Char& c, const Info& ci, int i, float tau, float* cap_out) {
  float cap = activation_cap(tau, ci.total[i], c.fade_out[i], ci.cyclic[i]);
  if (cap_out) *cap_out = cap;
  int8_t st = c.status[i];
  return (_joined(st) && st != LEAVING) ? fmin_(c.ramp[i], cap) : 0.0f;
}

// --- weights and durations (_weights.py) -------------------------------------------------------

// _weights.layered_weights: written out slot by slot, sums left to right.
void layered_weights(int A, const float* priority, const float* activation, const bool* mask, float* w,
                     float* neutral) {
  float a[MAX_A], level_sum[MAX_A], take[MAX_A];
  bool rep[MAX_A];
  int count = 0, only = 0;
  for (int i = 0; i < A; ++i) {
    a[i] = mask[i] ? clip_(activation[i], 0.0f, 1.0f) : 0.0f;
    if (mask[i]) {
      ++count;
      only = i;
    }
  }
  if (count <= 1) {
    // The same operations with at most one slot taking part (the common case): its level
    // sum is a (plus zeros), nothing is above it (rem_before = 1), the others weigh 0.
    for (int i = 0; i < A; ++i) w[i] = 0.0f;
    float total = 0.0f;
    if (count == 1 && a[only] > 0.0f) {
      float sum = a[only];
      w[only] = fmin_(sum, 1.0f) * a[only] / sum;
      total = w[only];
    }
    if (neutral) *neutral = clip_(1.0f - total, 0.0f, 1.0f);
    return;
  }
  // Over the taking-part slots only, in slot order: the terms the other slots add are
  // +0 (to sums >= +0) and the factors they multiply by are 1, which change no bit.
  int m[MAX_A];
  int cnt = 0;
  for (int i = 0; i < A; ++i) {
    w[i] = 0.0f;
    if (mask[i]) m[cnt++] = i;
  }
  for (int u = 0; u < cnt; ++u) {
    const int i = m[u];
    float sum = 0.0f;
    for (int v = 0; v < cnt; ++v)
      if (priority[m[v]] == priority[i]) sum = sum + a[m[v]];
    level_sum[i] = sum;
    take[i] = fmin_(sum, 1.0f);
    bool seen = false;
    for (int v = 0; v < u; ++v) seen = seen || priority[m[v]] == priority[i];
    rep[i] = !seen;
  }
  for (int u = 0; u < cnt; ++u) {
    const int i = m[u];
    float rem_before = 1.0f;
    for (int v = 0; v < cnt; ++v) {
      const int j = m[v];
      if (rep[j] && priority[j] > priority[i]) rem_before = rem_before * (1.0f - take[j]);
    }
    if (level_sum[i] > 0.0f) w[i] = rem_before * take[i] * a[i] / level_sum[i];
  }
  float total = w[0];
  for (int i = 1; i < A; ++i) total = total + w[i];
  if (neutral) *neutral = clip_(1.0f - total, 0.0f, 1.0f);
}

// _weights.weighted_duration: sum v d / sum v, idle_step with no vote.
float weighted_duration(int A, const float* votes, const float* shares, float idle_step, bool* voted) {
  float total = votes[0];
  for (int i = 1; i < A; ++i) total = total + votes[i];
  *voted = total > 0.0f;
  float safe = *voted ? total : 1.0f;
  // _add of vd = votes * shares, left to right.
  float vd = votes[0] * shares[0];
  for (int i = 1; i < A; ++i) vd = vd + votes[i] * shares[i];
  return *voted ? vd / safe : idle_step;
}

// _weights.ramp_advance
inline float ramp_advance(float ramp, float slope, float h) { return clip_(ramp + slope * h, 0.0f, 1.0f); }

// --- planning (_planner.py) -----------------------------------------------------------------

// _planner.priority_order: stable_order(-priority): priority descending, ties to the
// lower slot (-0 == +0, NaN last, as JAX's sort keys).
void priority_order(int A, const float* priority, int* order) {
  float key[MAX_A];
  for (int i = 0; i < A; ++i) key[i] = -priority[i];
  auto lt = [&](int a, int b) { return key[a] < key[b] || (isnan_(key[b]) && !isnan_(key[a])); };
  for (int i = 0; i < A; ++i) {
    int j = i;
    while (j > 0 && lt(i, order[j - 1])) {
      order[j] = order[j - 1];
      --j;
    }
    order[j] = i;
  }
}

// _planner.plan_row's rule 2: the slot of the highest-priority foot candidate (the first
// among equals; slot 0 when there is none, as argmax of all -inf).
int rule2_best(int A, const Char& c, const int8_t* pc, const bool* part) {
  int best = 0;
  float best_score = 0.0f;
  for (int i = 0; i < A; ++i) {
    bool foot = part[i] && (pc[i] == RS || pc[i] == LS);
    float score = foot ? c.priority[i] : -INFINITY;
    if (i == 0 || argmax_beats(score, best_score)) {
      best = i;
      best_score = score;
    }
  }
  return best;
}

// _planner.plan_row: row j + 1 from row j (prev_e) for the participants; rules 1-3.
// ``info`` (recording, may be null): the rule used, rule 2's constraint phase and the
// candidates' phases (DS outside the participants), ``info = {rule, constraint}``.
void plan_row(const Ctx& x, const Char& c, const Info& ci, const int32_t* prev_e, const bool* part,
              int32_t* e_out, bool* adv_out, bool* rel_out, int8_t* info = nullptr, int8_t* cand_out = nullptr) {
  const int A = x.A;
  int32_t cand[MAX_A];
  int8_t pc[MAX_A], ph[MAX_A];
  for (int i = 0; i < A; ++i) {
    cand[i] = next_index(prev_e[i], ci.n[i], ci.cyclic[i]);
    pc[i] = x.lib.phase_at(c.clip[i], cand[i]);
    ph[i] = x.lib.phase_at(c.clip[i], prev_e[i]);
  }
  bool ok1 = combine_slots(A, pc, part) != ERR;
  bool hold[MAX_A], released[MAX_A];
  for (int i = 0; i < A; ++i) hold[i] = released[i] = false;
  int8_t rule = 1;
  if (info) info[1] = pc[rule2_best(A, c, pc, part)];  // recorded for every row, as the XLA engine's
  if (!ok1) {  // (select: rules 2 and 3 only matter when rule 1 fails)
    // Rule 2: the highest-priority foot candidate sets the constraint.
    int best = rule2_best(A, c, pc, part);
    int8_t opposite = static_cast<int8_t>(RS + LS - pc[best]);  // RS <-> LS
    bool hold2[MAX_A];
    int8_t p2[MAX_A];
    for (int i = 0; i < A; ++i) {
      hold2[i] = part[i] && pc[i] == opposite;
      p2[i] = hold2[i] ? ph[i] : pc[i];
    }
    bool ok2 = combine_slots(A, p2, part) != ERR;
    rule = ok2 ? 2 : 3;
    if (ok2) {
      for (int i = 0; i < A; ++i) hold[i] = hold2[i];
    } else {
      // Rule 3: greedy by priority.
      int order[MAX_A];
      priority_order(A, c.priority, order);
      int8_t run = DS;
      for (int k = 0; k < A; ++k) {
        int i = order[k];
        bool take = part[i];
        int8_t c_adv = _combine_jnp(run, pc[i]);
        int8_t c_hold = _combine_jnp(run, ph[i]);
        bool can_adv = c_adv != ERR, can_hold = c_hold != ERR;
        bool h = take && !can_adv && can_hold;
        bool r = take && !can_adv && !can_hold;
        run = (take && can_adv) ? c_adv : (h ? c_hold : run);
        hold[i] = h;
        released[i] = r;
      }
    }
  }
  for (int i = 0; i < A; ++i) {
    e_out[i] = hold[i] ? prev_e[i] : cand[i];
    adv_out[i] = part[i] && !hold[i];
    rel_out[i] = released[i] && part[i];
    if (cand_out) cand_out[i] = part[i] ? pc[i] : static_cast<int8_t>(DS);
  }
  if (info) info[0] = rule;
}

// _planner.row_combination: each window row's combined support (released count as DS).
void row_combination(const Ctx& x, const Char& c, int8_t* comb) {
  int8_t ph[MAX_A];
  bool m[MAX_A];
  for (int r = 0; r < x.K; ++r) {
    for (int i = 0; i < x.A; ++i) {
      ph[i] = x.lib.phase_at(c.clip[i], c.elem(i, r));
      m[i] = c.present(i, r) && !c.released(i, r);
    }
    comb[r] = combine_slots(x.A, ph, m);
  }
}

// _planner.can_join (with the phases of the entry rows, for choose_entry's score)
bool can_join(const Ctx& x, int32_t clip, int32_t e0, const int8_t* comb, int8_t* p, int32_t m) {
  int32_t e[MAX_K];
  entry_rows(x, clip, e0, e, m);
  bool ok = true;
  for (int r = 0; r < x.K; ++r) {
    p[r] = x.lib.phase_at(clip, e[r]);
    ok = ok && _combine_jnp(comb[r], p[r]) != ERR;
  }
  return ok;
}

// _planner.choose_entry: (e0, ok). Only the candidates e0 < n can join (oks is False
// beyond), and without a search only e0 = 0 is looked at (select).
int32_t choose_entry(const Ctx& x, int32_t clip, int8_t entry, const int8_t* comb, bool* ok, float dc,
                     bool hold_ok) {
  int32_t n = x.lib.length(clip);
  bool cyclic = x.lib.cyclic(clip);
  int8_t p[MAX_K];
  bool search = cyclic && entry != ENTRY_FIRST;
  if (!search) {
    *ok = (0 < n) && can_join(x, clip, 0, comb, p, hold_count(x, clip, 0, dc, hold_ok));
    return 0;
  }
  int32_t width = n < x.lib.L ? n : x.lib.L;
  bool any_ok = false;
  int32_t e_best = 0, e_same = 0, best_score = -1;
  for (int32_t e0 = 0; e0 < width; ++e0) {
    if (!can_join(x, clip, e0, comb, p, hold_count(x, clip, e0, dc, hold_ok))) continue;
    if (!any_ok) e_best = e0;
    any_ok = true;
    if (entry != ENTRY_SAME) break;
    int32_t score = 0;
    for (int r = 0; r < x.K; ++r) score += (p[r] == comb[r] && (comb[r] == RS || comb[r] == LS)) ? 1 : 0;
    if (score > best_score) {
      best_score = score;
      e_same = e0;
    }
  }
  *ok = any_ok;
  if (!any_ok) return 0;
  return entry == ENTRY_SAME ? e_same : e_best;
}

// _planner.leave_pass: in slot order, a leaver leaves rows 0 and 1 if both stay compatible.
void leave_pass(const Ctx& x, const Char& c, const bool* leaving, bool* left) {
  const int A = x.A;
  int8_t ph0[MAX_A], ph1[MAX_A];
  bool keep0[MAX_A], keep1[MAX_A];
  for (int i = 0; i < A; ++i) {
    ph0[i] = x.lib.phase_at(c.clip[i], c.elem(i, 0));
    ph1[i] = x.lib.phase_at(c.clip[i], c.elem(i, 1));
    keep0[i] = c.present(i, 0) && !c.released(i, 0);
    keep1[i] = c.present(i, 1) && !c.released(i, 1);
  }
  for (int i = 0; i < A; ++i) {
    left[i] = false;
    if (!leaving[i]) continue;  // (select: go = leaving & ok)
    bool k0 = keep0[i], k1 = keep1[i];
    keep0[i] = keep1[i] = false;
    bool ok = combine_slots(A, ph0, keep0) != ERR && combine_slots(A, ph1, keep1) != ERR;
    if (ok) {
      left[i] = true;
    } else {
      keep0[i] = k0;
      keep1[i] = k1;
    }
  }
}

// --- freezing and joins (_boundary.py) -------------------------------------------------------

// _boundary._vote_activation (slot i)
inline float _vote_activation(const Char& c, int i, float eff, float cap) {
  return c.status[i] == STOPPING ? eff : fmin_(1.0f, cap);
}

// _boundary._freeze_row: shares, votes and duration of window row j. With
// recompute_shares the row's shares (and the held remainder) are computed and written;
// else the frozen shares are kept. Writes dur[j], voted[j], clamped[j]; returns clamped.
bool _freeze_row(const Ctx& x, Char& c, const Info& ci, int j, const float* eff, const float* cap,
                 bool recompute_shares) {
  const int A = x.A;
  float d[MAX_A], v_act[MAX_A], v[MAX_A];
  bool voters[MAX_A];
  for (int i = 0; i < A; ++i) {
    int32_t e = c.elem(i, j);
    bool present = c.present(i, j);
    if (recompute_shares) {
      float full = x.lib.duration_at(c.clip[i], e, ci.n[i], ci.cyclic[i]);
      float m = c.adv(i, j) ? full : c.rem[i];
      int32_t count = 1, run = 1;
      for (int r = j + 1; r < x.K; ++r) {
        run = run * ((c.present(i, r) && !c.adv(i, r)) ? 1 : 0);
        count += run;
      }
      d[i] = present ? m / static_cast<float>(count) : 0.0f;
      c.rem[i] = present ? m - d[i] : 0.0f;
    } else {
      d[i] = c.share(i, j);
    }
    int8_t st = c.status[i];
    voters[i] = present && st != LEAVING && _joined(st) && !past_end(e, ci.n[i], ci.cyclic[i]);
    v_act[i] = _vote_activation(c, i, eff[i], cap[i]);
  }
  // A held element casts no vote while an advancing action votes.
  bool any_adv = false;
  for (int i = 0; i < A; ++i) any_adv = any_adv || (voters[i] && c.adv(i, j));
  if (any_adv)
    for (int i = 0; i < A; ++i) voters[i] = voters[i] && c.adv(i, j);
  layered_weights(A, c.priority, v_act, voters, v, nullptr);
  if (c.rec)
    for (int i = 0; i < A; ++i) c.rec->vote(i, j) = v[i];
  bool voted;
  float dur = weighted_duration(A, v, d, x.idle_step, &voted);
  bool clamped = dur < x.min_step;
  dur = fmax_(dur, x.min_step);
  if (recompute_shares)
    for (int i = 0; i < A; ++i) c.share(i, j) = d[i];
  c.dur[j] = dur;
  c.voted[j] = voted;
  c.clamped[j] = clamped;
  return clamped;
}

// _boundary._refreeze: rows' durations re-frozen with the frozen shares.
void _refreeze(const Ctx& x, Char& c, const Info& ci, int j0, int j1, const float* eff, const float* cap) {
  for (int j = j0; j <= j1; ++j) _freeze_row(x, c, ci, j, eff, cap, false);
}

// _boundary._join: slot i joins at element e0 and progress f (step-relative time uj), its
// entry element shown in m rows (m - 1 holds); row1_frozen: row 1's share is set here.
void _join(const Ctx& x, Char& c, int i, int32_t e0, float f, float uj, int32_t m, bool row1_frozen) {
  int32_t clip = c.clip[i];
  int32_t n = x.lib.length(clip);
  bool cyclic = x.lib.cyclic(clip);
  int32_t rows[MAX_K];
  entry_rows(x, clip, e0, rows, m);
  float full0 = x.lib.duration_at(clip, rows[0], n, cyclic);
  bool held = m > 1;
  float l0 = held ? full0 / static_cast<float>(m) : full0;
  float rest = full0 - l0;
  float l1 = held ? rest / static_cast<float>(m - 1) : x.lib.duration_at(clip, rows[1], n, cyclic);
  float rem = held ? (row1_frozen ? rest - l1 : rest) : 0.0f;
  float tau = x.lib.start_at(clip, e0) + f * full0;
  float fi = c.fade_in[i];
  bool instant = fi <= 0.0f;
  float safe_fi = instant ? 1.0f : fi;
  c.status[i] = ACTIVE;
  for (int r = 0; r < x.K; ++r) {
    c.elem(i, r) = static_cast<int16_t>(rows[r]);
    c.present(i, r) = true;
    c.adv(i, r) = r == 0 || r >= m;
    c.released(i, r) = false;
  }
  c.ramp[i] = instant ? 1.0f : 0.0f;
  c.slope[i] = instant ? 0.0f : 1.0f / safe_fi;
  c.tau0[i] = tau;
  c.seg0[i] = uj;
  c.has_prev[i] = false;
  c.share(i, 0) = l0;
  c.share(i, 1) = l1;
  c.rem[i] = rem;
  c.share_prev[i] = 0.0f;
  if (c.rec) c.rec->vote(i, 0) = c.rec->vote(i, 1) = 0.0f;
}

// _boundary._try_pending: the eligible pending requests in queue order (age descending,
// ties to the lower slot), each seeing the previous joins.
void _try_pending(const Ctx& x, Char& c, const bool* eligible, float f, float uj, bool hold_ok,
                  bool row1_frozen, bool* joined, bool* dropped) {
  const int A = x.A;
  int order[MAX_A];
  for (int i = 0; i < A; ++i) {  // stable_order(-age): stable by age descending
    int j = i;
    while (j > 0 && c.age[i] > c.age[order[j - 1]]) {
      order[j] = order[j - 1];
      --j;
    }
    order[j] = i;
  }
  for (int i = 0; i < A; ++i) joined[i] = dropped[i] = false;
  int8_t comb[MAX_K];
  for (int q = 0; q < A; ++q) {
    int i = order[q];
    bool go = eligible[i] && c.status[i] == PENDING;
    if (!go) continue;  // (select: nothing changes for a slot that does not go)
    row_combination(x, c, comb);
    bool ok;
    float dc = c.dur[0];
    int32_t e0 = choose_entry(x, c.clip[i], c.entry[i], comb, &ok, dc, hold_ok);
    bool join = ok, fail = !ok;
    int32_t rd = c.tried[i] ? c.retries[i] + 1 : 0;
    bool drop = fail && (x.max_start_delay >= 0) && (rd >= x.max_start_delay);
    if (join) _join(x, c, i, e0, f, uj, hold_count(x, c.clip[i], e0, dc, hold_ok), row1_frozen);
    if (join && c.rec) {
      c.rec->fresh[i] = true;
      c.rec->join_failed[i] = rd;
    }
    c.tried[i] = true;
    if (fail) c.retries[i] = rd;
    if (drop) c.status[i] = FREE;
    joined[i] = join;
    dropped[i] = drop;
  }
}

// The weights and activations at a step's start (recording): w_start, a_start.
void _record_start(const Ctx& x, const Char& c, const float* eff) {
  bool m[MAX_A];
  for (int i = 0; i < x.A; ++i) m[i] = _joined(c.status[i]) && c.present(i, 0);
  layered_weights(x.A, c.priority, eff, m, c.rec->w_start, nullptr);
  for (int i = 0; i < x.A; ++i) c.rec->a_start[i] = eff[i];
}

// _boundary.step_record: the record of the current step (row 0) as it stands, into the
// character's record row ``row`` (recording only).
void step_record(const Ctx& x, const Char& c, int row, float duration, bool cut, bool reset, float offset) {
  const RC& r = *c.rec;
  if (row >= r.R) return;  // (beyond the rows: dropped, as a scatter out of bounds)
  const Records& o = r.out;
  const int A = x.A;
  const int64_t k = r.row0 + row;
  int8_t ph[MAX_A];
  bool m[MAX_A];
  for (int i = 0; i < A; ++i) {
    ph[i] = x.lib.phase_at(c.clip[i], c.elem(i, 0));
    m[i] = c.present(i, 0) && !c.released(i, 0);
  }
  o.valid[k] = true; o.offset[k] = offset; o.duration[k] = duration; o.cut[k] = cut; o.reset[k] = reset;
  o.clamped[k] = c.clamped[0]; o.voted[k] = c.voted[0]; o.support[k] = combine_slots(A, ph, m);
  o.rule[k] = r.plan_rule[0]; o.constraint[k] = r.plan_x[0];
  for (int i = 0; i < A; ++i) {
    const int64_t ki = k * A + i;
    o.present[ki] = c.present(i, 0); o.adv[ki] = c.adv(i, 0); o.released[ki] = c.released(i, 0);
    o.planned[ki] = r.planned(i, 0); o.clip[ki] = c.clip[i]; o.elem[ki] = c.elem(i, 0); o.phase[ki] = ph[i];
    o.tau0[ki] = c.tau0[i]; o.seg0[ki] = c.seg0[i]; o.share[ki] = c.share(i, 0); o.vote[ki] = r.vote(i, 0);
    o.weight[ki] = r.w_start[i]; o.activation[ki] = r.a_start[i]; o.fresh[ki] = r.fresh[i];
    o.priority[ki] = c.priority[i]; o.candidate[ki] = r.plan_cand(i, 0);
  }
}

// _boundary.boundary: ends step c (at u = D_c, or at u when cut) and enters step c + 1.
// Recording: the step that ends goes to record row ``row``, ``offset`` real seconds into the frame.
void boundary(const Ctx& x, Char& c, bool cut, Flags& fl, int row = 0, float offset = 0.0f) {
  const int A = x.A, K = x.K;
  Info ci;
  clip_info(x, c, ci);
  float dc = c.dur[0];
  float d_actual = cut ? fmin_(c.u, dc) : dc;
  if (c.rec) {  // the record, then its fields shift with the window
    step_record(x, c, row, d_actual, cut, false, offset);
    RC& r = *c.rec;
    for (int i = 0; i < A; ++i) {
      for (int q = 0; q + 1 < K; ++q) r.planned(i, q) = r.planned(i, q + 1), r.plan_cand(i, q) = r.plan_cand(i, q + 1);
      r.planned(i, K - 1) = false;
      r.plan_cand(i, K - 1) = 0;
      r.vote(i, 0) = r.vote(i, 1);
      r.vote(i, 1) = 0.0f;
      r.fresh[i] = false;
    }
    for (int q = 0; q + 1 < K; ++q) r.plan_rule[q] = r.plan_rule[q + 1], r.plan_x[q] = r.plan_x[q + 1];
    r.plan_rule[K - 1] = r.plan_x[K - 1] = 0;
  }
  // Motion time reached at the boundary (a cut ends the linear segment early).
  for (int i = 0; i < A; ++i) {
    float seg0 = c.seg0[i];
    float played = _played(c, i);
    if (cut) {  // (select: frac is 1 without a cut, and played * 1 == played)
      float seg_len = (dc - seg0 > 0.0f) ? dc - seg0 : 1.0f;
      float frac = clip_((d_actual - seg0) / seg_len, 0.0f, 1.0f);
      played = played * frac;
    }
    bool present0 = c.present(i, 0);
    // Shift the window one row.
    for (int r = 0; r + 1 < K; ++r) {
      c.elem(i, r) = c.elem(i, r + 1);
      c.present(i, r) = c.present(i, r + 1);
      c.adv(i, r) = c.adv(i, r + 1);
      c.released(i, r) = c.released(i, r + 1);
    }
    c.elem(i, K - 1) = 0;
    c.present(i, K - 1) = false;
    c.adv(i, K - 1) = false;
    c.released(i, K - 1) = false;
    float start_e = x.lib.start_at(c.clip[i], c.elem(i, 0));
    float tau_lin = _wrap_step(c.tau0[i] + played, ci.cyclic[i], ci.total[i]);
    c.tau0[i] = (c.present(i, 0) && c.adv(i, 0)) ? start_e : tau_lin;
    c.seg0[i] = 0.0f;
    c.has_prev[i] = present0 && c.present(i, 0) && (d_actual - seg0 > 0.0f);
    c.t_prev[i] = seg0 - d_actual;
    c.share_prev[i] = played;
    c.share(i, 0) = c.share(i, 1);
    c.share(i, 1) = 0.0f;
  }
  c.dur[0] = c.dur[1];
  c.voted[0] = c.voted[1];
  c.voted[1] = false;
  c.clamped[0] = c.clamped[1];
  c.clamped[1] = false;
  float u = c.u;
  c.u = cut ? 0.0f : fmax_(u - dc, 0.0f);
  c.u_err = cut ? 0.0f : c.u_err + fmin_(u - dc, 0.0f);

  // Activations at the boundary's own time; zero activation -> leaving.
  bool newly[MAX_A], leaving[MAX_A], left[MAX_A];
  bool replan = false;
  for (int i = 0; i < A; ++i) {
    float cap;
    float eff = _effective(c, ci, i, c.tau0[i], &cap);
    newly[i] = (c.status[i] == STOPPING && eff <= 0.0f) || (c.status[i] == ACTIVE && cap <= 0.0f);
    if (newly[i]) {
      c.status[i] = LEAVING;
      for (int r = 2; r < K; ++r) c.present(i, r) = false;
      replan = true;
    }
    leaving[i] = c.status[i] == LEAVING;
  }
  leave_pass(x, c, leaving, left);
  for (int i = 0; i < A; ++i) {
    if (!left[i]) continue;
    c.status[i] = FREE;
    for (int r = 0; r < K; ++r) c.present(i, r) = c.adv(i, r) = c.released(i, r) = false;
    replan = true;
  }
  for (int i = 0; i < A; ++i) leaving[i] = c.status[i] == LEAVING;

  // Plan rows 2 .. K - 1 (all of them after a leave, else only the new last row).
  bool any_released = false;
  for (int j = 2; j < K; ++j) {
    if (!(replan || j == K - 1)) continue;  // (select: `do` false keeps the row)
    int32_t prev_e[MAX_A], e[MAX_A];
    bool part[MAX_A], advj[MAX_A], rel[MAX_A];
    for (int i = 0; i < A; ++i) {
      part[i] = c.present(i, j - 1) && !leaving[i];
      prev_e[i] = c.elem(i, j - 1);
    }
    int8_t info[2], cand[MAX_A];
    plan_row(x, c, ci, prev_e, part, e, advj, rel, c.rec ? info : nullptr, c.rec ? cand : nullptr);
    if (c.rec) {
      for (int i = 0; i < A; ++i) c.rec->planned(i, j) = part[i], c.rec->plan_cand(i, j) = cand[i];
      c.rec->plan_rule[j] = info[0];
      c.rec->plan_x[j] = info[1];
    }
    for (int i = 0; i < A; ++i) {
      c.elem(i, j) = static_cast<int16_t>(part[i] ? e[i] : 0);
      c.present(i, j) = part[i];
      c.adv(i, j) = advj[i];
      c.released(i, j) = rel[i];
      any_released = any_released || rel[i];
    }
  }

  // Pending starts, queue order, at f = 0.
  bool pending[MAX_A], joined[MAX_A], dropped[MAX_A];
  bool idle = true, any_pending = false;
  for (int i = 0; i < A; ++i) {
    pending[i] = c.status[i] == PENDING;
    any_pending = any_pending || pending[i];
    if (c.present(i, 0) && c.status[i] != LEAVING && _joined(c.status[i])) idle = false;
  }
  bool any_joined = false;
  if (any_pending) {
    bool hold_ok = c.voted[0] && !idle && !x.join_vote;  // (a joiner is held where D_c stays)
    _try_pending(x, c, pending, 0.0f, 0.0f, hold_ok, false, joined, dropped);
    for (int i = 0; i < A; ++i) any_joined = any_joined || joined[i];
  } else {
    for (int i = 0; i < A; ++i) joined[i] = dropped[i] = false;
  }
  float eff[MAX_A], cap[MAX_A];  // (a join changes no clip: the same clip facts)
  for (int i = 0; i < A; ++i) eff[i] = _effective(c, ci, i, c.tau0[i], &cap[i]);
  bool redo = (!c.voted[0] || idle || x.join_vote) && any_joined;
  if (redo) _refreeze(x, c, ci, 0, 0, eff, cap);
  bool clamped = _freeze_row(x, c, ci, 1, eff, cap, true);
  bool clamped_now = clamped || (c.clamped[0] && redo);
  if (c.rec) _record_start(x, c, eff);
  for (int i = 0; i < A; ++i) {
    fl.joined[i] = joined[i];
    fl.dropped[i] = dropped[i];
  }
  fl.released = any_released;
  fl.clamped = clamped_now;
  fl.stop_ignored = false;
  fl.cut = cut;
}

// --- time (_advance.py) -----------------------------------------------------------------------

// _advance.sanitize_rate: a rate that is not finite and positive is clamped (flagged).
inline float sanitize_rate(float rate, bool* bad) {
  *bad = !(std::isfinite(rate) && rate > 0.0f);
  float fixed = isnan_(rate) ? 1.0f : clip_(rate, 1e-3f, 1e3f);
  return *bad ? fixed : rate;
}

// _advance._advance_neutral: the neutral clip's sequence time h_char = rate * dt later
// (wrapped): neutral_tau + rate * dt.
void _advance_neutral(const Ctx& x, Char& c, float rate, float dt) {
  int32_t neutral = *x.lib.l.neutral;
  if (neutral < 0) {  // (select: without a neutral clip its time is 0)
    c.neutral_tau = 0.0f;
    return;
  }
  bool cyclic = x.lib.cyclic(neutral);
  float total = x.lib.total(neutral);
  float t = c.neutral_tau + rate * dt;
  float safe = total > 0.0f ? total : 1.0f;
  c.neutral_tau = cyclic ? mod_(t, safe) : fmin_(t, total);
}

// _advance._advance_time: TwoSum accumulation of the step clock, and the ramps. ``y``
// is h_char + u_err, its first operation, which the callers form: the quiet step's
// h_char is the product rate * dt (rate * dt + u_err); the advance loop's are differences.
void _advance_time(const Ctx& x, Char& c, float y, float h_real) {
  float t = c.u + y;
  float bp = t - c.u;
  float err = (c.u - (t - bp)) + (y - bp);
  c.u = t;
  c.u_err = err;
  for (int i = 0; i < x.A; ++i) c.ramp[i] = ramp_advance(c.ramp[i], c.slope[i], h_real);
}

inline void age_one(const Ctx& x, Char& c) {
  for (int i = 0; i < x.A; ++i) c.age[i] = c.age[i] + 1 < AGE_MAX ? c.age[i] + 1 : AGE_MAX;
}

// _advance.advance: one frame of time, crossing up to MAX_CROSSINGS boundaries (the idle
// cut first, at zero time). Returns the crossings; overflow: time left for another.
// Recording: the records start at row ``first``; a join's join_offset is the real time
// into the frame of its boundary.
int32_t advance(const Ctx& x, Char& c, float rate, bool cut, Flags& flags, bool* overflow, int first = 0) {
  float left = rate * x.dt;
  _advance_neutral(x, c, rate, x.dt);
  int32_t count = 0;
  float elapsed = 0.0f;
  flags.zeros(x.A);
  while (cut || (count < MAX_CROSSINGS && c.dur[0] - c.u <= left)) {
    float h = cut ? 0.0f : fmax_(c.dur[0] - c.u, 0.0f);
    _advance_time(x, c, h + c.u_err, h / rate);
    Flags fl;
    elapsed = elapsed + h / rate;
    boundary(x, c, cut, fl, first + count + ((!cut && flags.cut) ? 1 : 0), elapsed);
    if (c.rec)
      for (int i = 0; i < x.A; ++i)
        if (fl.joined[i]) c.rec->join_offset[i] = elapsed;
    left = left - h;
    count += cut ? 0 : 1;
    flags.merge(fl, x.A);
    cut = false;
  }
  *overflow = c.dur[0] - c.u <= left;  // would need another crossing: carried in u
  _advance_time(x, c, left + c.u_err, left / rate);
  age_one(x, c);
  return count;
}

// --- commands (_commands.py) ---------------------------------------------------------------------

// _commands.apply_commands: resets, then stops, then starts (slot order), then first
// tries. Returns cut (an idle character must end its step now).
bool apply_commands(const Ctx& x, Char& c, const Cmd& cmd, Flags& flags) {
  const int A = x.A;
  flags.zeros(A);
  bool dropped[MAX_A];
  // Resets (_commands._reset: a fresh state, alive kept; the pending starts dropped).
  for (int i = 0; i < A; ++i) dropped[i] = cmd.reset && c.status[i] == PENDING;
  if (cmd.reset && c.rec) step_record(x, c, 0, fmin_(c.u, c.dur[0]), false, true, 0.0f);  // the step it ends
  if (cmd.reset) init_state(x, c);

  // Stops (the activation from the state before any stop: slot i's depends on slot i only).
  Info ci;
  clip_info(x, c, ci);
  bool any_ignored = false;
  for (int i = 0; i < A; ++i) {
    bool st = cmd.stop[i];
    if (!st) continue;
    int8_t s0 = c.status[i];
    bool cancel = s0 == PENDING;
    bool ignored = s0 == FREE || s0 == STOPPING || s0 == LEAVING;
    bool begin = s0 == ACTIVE;
    any_ignored = any_ignored || ignored;
    if (cancel) {
      c.status[i] = FREE;
      dropped[i] = true;
    }
    if (begin) {  // (select: the warp and the activation only matter here)
      float tau = _warp_now(x, c, ci, i, c.u);
      float eff = _effective(c, ci, i, tau, nullptr);
      float fo = cmd.stop_fade[i] >= 0.0f ? cmd.stop_fade[i] : c.fade_out[i];
      bool instant = fo <= 0.0f;
      float safe_fo = instant ? 1.0f : fo;
      c.status[i] = STOPPING;
      c.ramp[i] = instant ? 0.0f : eff;
      c.slope[i] = instant ? 0.0f : -1.0f / safe_fo;
    }
  }

  // Starts.
  bool fresh[MAX_A];
  bool any_new = false;
  for (int i = 0; i < A; ++i) {
    bool start = cmd.start[i];
    fresh[i] = start && c.status[i] == FREE;
    if (start && !fresh[i]) dropped[i] = true;  // busy
    if (fresh[i]) {
      any_new = true;
      c.status[i] = PENDING;
      c.clip[i] = cmd.clip[i];
      c.priority[i] = cmd.priority[i];
      c.fade_in[i] = cmd.fade_in[i];
      c.fade_out[i] = cmd.fade_out[i];
      c.entry[i] = cmd.entry[i];
      c.tried[i] = false;
      c.retries[i] = 0;
      c.age[i] = 0;
    }
  }

  // First tries.
  bool idle = true;
  for (int i = 0; i < A; ++i)
    if (c.present(i, 0) && c.status[i] != LEAVING && _joined(c.status[i])) idle = false;
  float u = c.u;
  bool do_cut = any_new && idle && u > 0.0f;
  bool at_start = any_new && idle && u <= 0.0f;
  bool joined[MAX_A], dropped_t[MAX_A], eligible[MAX_A];
  bool any_eligible = false;
  if (any_new) {
    clip_info(x, c, ci);  // the started clips
    for (int i = 0; i < A; ++i) {
      eligible[i] = fresh[i] && !do_cut && (at_start || ci.cyclic[i]);
      any_eligible = any_eligible || eligible[i];
    }
  }
  bool any_joined = false;
  if (any_eligible) {  // (select: _try_pending changes nothing without an eligible slot)
    float dc = c.dur[0];
    float f = at_start ? 0.0f : clip_(u / (dc > 0.0f ? dc : 1.0f), 0.0f, 1.0f);
    float uj = at_start ? 0.0f : u;
    bool hold_ok = !at_start && u <= 0.0f && c.voted[0] && !x.join_vote;
    _try_pending(x, c, eligible, f, uj, hold_ok, true, joined, dropped_t);
    for (int i = 0; i < A; ++i) any_joined = any_joined || joined[i];
  } else {
    for (int i = 0; i < A; ++i) joined[i] = dropped_t[i] = false;
  }
  // A join at u = 0 re-freezes the step and the next with its vote if the step had none
  // (or with join_vote).
  bool refreeze = (at_start || (u <= 0.0f && (!c.voted[0] || x.join_vote))) && any_joined;
  if (refreeze) {
    float eff2[MAX_A], cap2[MAX_A];
    for (int i = 0; i < A; ++i) eff2[i] = _effective(c, ci, i, c.tau0[i], &cap2[i]);
    _refreeze(x, c, ci, 0, 1, eff2, cap2);
    for (int i = 0; i < A; ++i)
      if (joined[i]) c.rem[i] = 0.0f;
  }
  if (c.rec && any_new) {  // an idle step starting now starts with these weights; a joiner's are 0
    float eff2[MAX_A], w[MAX_A];
    bool m[MAX_A];
    for (int i = 0; i < A; ++i) {
      eff2[i] = _effective(c, ci, i, c.tau0[i], nullptr);
      m[i] = _joined(c.status[i]) && c.present(i, 0);
    }
    layered_weights(A, c.priority, eff2, m, w, nullptr);
    for (int i = 0; i < A; ++i) {
      if (at_start) c.rec->w_start[i] = w[i], c.rec->a_start[i] = eff2[i];
      else if (joined[i]) c.rec->w_start[i] = c.rec->a_start[i] = 0.0f;
    }
  }
  for (int i = 0; i < A; ++i) {
    flags.joined[i] = joined[i];
    flags.dropped[i] = dropped[i] || dropped_t[i];
  }
  flags.clamped = refreeze && (c.clamped[0] || c.clamped[1]);
  flags.stop_ignored = any_ignored;
  return do_cut;
}

// --- the frame's outputs (_evaluate.py) -----------------------------------------------------------

// _evaluate.evaluate: per-slot outputs at the current time, into the frame. support_in:
// the known support (the quiet step's support_prev), else null (combined from row 0).
// Returns the support. The warp and activation of a slot that does not play reach no
// output (select), so only the playing slots compute them.
int8_t evaluate(const Ctx& x, const Char& c, Out& o, const int8_t* support_in) {
  const int A = x.A;
  Info ci;
  clip_info(x, c, ci);
  float u = fmin_(c.u, c.dur[0]);
  float tau[MAX_A], eff[MAX_A], w[MAX_A];
  bool plays[MAX_A], mask[MAX_A];
  int8_t phases[MAX_A];
  for (int i = 0; i < A; ++i) {
    plays[i] = _joined(c.status[i]) && c.present(i, 0);
    if (plays[i]) {
      tau[i] = _warp_now(x, c, ci, i, u);
      eff[i] = _effective(c, ci, i, tau[i], nullptr);
    } else {
      tau[i] = eff[i] = 0.0f;
    }
    phases[i] = c.present(i, 0) ? x.lib.phase_at(c.clip[i], c.elem(i, 0)) : static_cast<int8_t>(DS);
    mask[i] = c.present(i, 0) && !c.released(i, 0);
  }
  float neutral;
  layered_weights(A, c.priority, eff, plays, w, &neutral);
  int8_t support = support_in ? *support_in : combine_slots(A, phases, mask);
  for (int i = 0; i < A; ++i) {
    o.clip[i] = plays[i] ? c.clip[i] : -1;
    o.motion_time[i] = plays[i] ? tau[i] + x.lib.clip_tau0(c.clip[i]) : 0.0f;
    o.weight[i] = w[i];
    o.activation[i] = plays[i] ? eff[i] : 0.0f;
    o.phase[i] = phases[i];
  }
  o.neutral = neutral;
  o.support = support;
  return support;
}

// _evaluate._footsteps: which foot landed or lifted between two supports.
inline int8_t _footsteps(int8_t prev, int8_t now) {
  bool pl = prev == DS || prev == LS, pr = prev == DS || prev == RS;
  bool nl = now == DS || now == LS, nr = now == DS || now == RS;
  return static_cast<int8_t>((nl && !pl ? LEFT_LANDED : 0) + (pl && !nl ? LEFT_LIFTED : 0) +
                             (nr && !pr ? RIGHT_LANDED : 0) + (pr && !nr ? RIGHT_LIFTED : 0));
}

// _evaluate._finish: the frame (quiet: last frame's support, no footstep, no write-back).
void _finish(const Ctx& x, Char& c, Out& o, float rate, bool rate_bad, const Flags& flags, int32_t count,
             bool overflow, bool quiet) {
  if (quiet) {
    evaluate(x, c, o, &c.support_prev);
    o.footsteps = 0;
  } else {
    int8_t support = evaluate(x, c, o, nullptr);
    o.footsteps = _footsteps(c.support_prev, support);
    c.support_prev = support;
  }
  int32_t neutral = *x.lib.l.neutral;
  o.neutral_time = neutral >= 0 ? c.neutral_tau + x.lib.clip_tau0(neutral) : 0.0f;
  bool pending = false;
  for (int i = 0; i < x.A; ++i) {
    o.status[i] = c.status[i];
    o.joined[i] = flags.joined[i];
    o.dropped[i] = flags.dropped[i];
    pending = pending || c.status[i] == PENDING;
  }
  o.rate = rate;
  o.pending = pending;
  o.released = flags.released;
  o.clamped = flags.clamped;
  o.overflow = overflow;
  o.cut = flags.cut;
  o.stop_ignored = flags.stop_ignored;
  o.rate_clamped = rate_bad;
  o.boundaries = count + (flags.cut ? 1 : 0);
}

// --- the frame step (_engine.py) ------------------------------------------------------------------

// _engine.frame_step: commands at the frame's start, advance, outputs at its end.
void frame_step(const Ctx& x, Char& c, const Cmd& cmd, float rate_in, Out& o) {
  bool rate_bad;
  float rate = sanitize_rate(rate_in, &rate_bad);
  Flags flags, aflags;
  bool cut = apply_commands(x, c, cmd, flags);
  if (c.rec)
    for (int i = 0; i < x.A; ++i) c.rec->join_offset[i] = 0.0f;
  bool overflow;
  int32_t count = advance(x, c, rate, cut, aflags, &overflow, cmd.reset ? 1 : 0);
  flags.merge(aflags, x.A);
  _finish(x, c, o, rate, rate_bad, flags, count, overflow, false);
}

// _engine.quiet_step: frame_step for a frame with no command and no step boundary.
void quiet_step(const Ctx& x, Char& c, float rate_in, Out& o) {
  bool rate_bad;
  float rate = sanitize_rate(rate_in, &rate_bad);
  float left = rate * x.dt;
  _advance_neutral(x, c, rate, x.dt);
  _advance_time(x, c, rate * x.dt + c.u_err, left / rate);  // left + u_err
  age_one(x, c);
  Flags flags;
  flags.zeros(x.A);
  _finish(x, c, o, rate, rate_bad, flags, 0, false, true);
}

// _engine.needs_full_step: commands, or a step boundary within this frame (``dur0``, ``u``:
// the character's step duration and step time; frame_range's lane test reads them from the
// blocks without building a Char).
bool needs_full_step(const Ctx& x, float dur0, float u, const Cmd& cmd, float rate_in) {
  bool rate_bad;
  float rate = sanitize_rate(rate_in, &rate_bad);
  float left = rate * x.dt;
  bool has_cmd = cmd.reset;
  for (int i = 0; i < x.A; ++i) has_cmd = has_cmd || cmd.stop[i] || cmd.start[i];
  return has_cmd || (dur0 - u <= left);
}

// _population._dead_frame: clip -1, every other field 0 (dropped: the despawned's pending).
void _dead_frame(const Ctx& x, Out& o, const bool* dropped) {
  for (int i = 0; i < x.A; ++i) {
    o.clip[i] = -1; o.motion_time[i] = 0.0f; o.weight[i] = 0.0f; o.activation[i] = 0.0f;
    o.phase[i] = DS; o.status[i] = FREE; o.joined[i] = false; o.dropped[i] = dropped ? dropped[i] : false;
  }
  o.neutral = 0.0f; o.neutral_time = 0.0f; o.support = DS; o.rate = 0.0f; o.footsteps = 0; o.pending = false;
  o.released = false; o.clamped = false; o.overflow = false; o.cut = false; o.stop_ignored = false;
  o.rate_clamped = false; o.boundaries = 0;
}


// --- the quiet step in SIMD lanes ---------------------------------------------------------------
//
// The quiet characters (about 95 % of a frame's) take quiet_step's arithmetic W at a time,
// one character per lane of GCC vectors (AVX2: 8 float32 lanes): their fields are gathered
// from the state's blocks into per-slot lane vectors, stepped and evaluated there, and
// scattered back into the state and the frame. Each lane computes exactly quiet_step's
// operations in quiet_step's order (vector IEEE adds, multiplies and divisions round as the
// scalar ones; no FMA, nothing reassociated); quiet_step's branches become selects, and a
// value a select drops reaches no output (the unselected side of a guarded division is
// computed and dropped, so the build needs no trapping math). fmax_v / fmin_v are
// fmax_ / fmin_ lane by lane (NaN first, then +0 over -0). layered_weights' slot loops run
// over every slot with selects where the scalar version skips the slots that do not play
// (they add +0 to sums >= +0, and the factors they would multiply by are selected away).
// CROWDSYNC_FAST_LANES=0 (read at every frame) takes every quiet character through
// quiet_step instead (the reference the lanes are tested against bit for bit).

constexpr int W = 8;  // lanes
typedef float vf __attribute__((vector_size(W * sizeof(float))));
typedef int32_t vi __attribute__((vector_size(W * sizeof(int32_t))));

inline vf splat(float x) { return vf{} + x; }
inline vi splati(int32_t x) { return vi{} + x; }
inline vi isnan_v(vf x) { return x != x; }
inline vi signbit_v(vf x) { return reinterpret_cast<vi&>(x) < 0; }

// fmax_ / fmin_ lane by lane: a NaN a, else a NaN b, else the signed zero rule, else the larger.
inline vf fmax_v(vf a, vf b) {
  vf r = a > b ? a : b;
  r = a == b ? (signbit_v(a) ? b : a) : r;
  r = isnan_v(b) ? b : r;
  return isnan_v(a) ? a : r;
}
inline vf fmin_v(vf a, vf b) {
  vf r = a < b ? a : b;
  r = a == b ? (signbit_v(a) ? a : b) : r;
  r = isnan_v(b) ? b : r;
  return isnan_v(a) ? a : r;
}
inline vf clip_v(vf x, float lo, float hi) { return fmin_v(fmax_v(x, splat(lo)), splat(hi)); }
inline vf clip_v(vf x, float lo, vf hi) { return fmin_v(fmax_v(x, splat(lo)), hi); }

// _warp._safe_div in lanes.
inline vf safe_div_v(vf num, vf den, vi ok) { return ok ? num / den : splat(0.0f); }
inline vf secant_v(vf t0, vf t1, vf y0, vf y1, vi present) {
  vf dt = t1 - t0;
  return safe_div_v(y1 - y0, dt, present & (dt > 0.0f));
}
inline vf cardinal_v(vf t_prev, vf t_next, vf dy, vf d_left, vf d_right, float tension) {
  vf span = t_next - t_prev;
  vf m = (1.0f - tension) * safe_div_v(dy, span, span > 0.0f);
  return clip_v(m, 0.0f, 3.0f * fmin_v(d_left, d_right));
}

// One chunk's quiet characters, a lane each: quiet_step's inputs (gathered), then its results.
struct Lanes {
  vf rate_in, u, u_err, ntau, dur0, dur1;
  vf priority[MAX_A], fade_out[MAX_A], ramp[MAX_A], slope[MAX_A], share0[MAX_A], share1[MAX_A],
      t_prev[MAX_A], share_prev[MAX_A], tau0[MAX_A], seg0[MAX_A], total[MAX_A];
  vf clip_tau0[MAX_A];  // of the slot's clip
  vi status[MAX_A], present0[MAX_A], present1[MAX_A], has_prev[MAX_A], cyclic[MAX_A], age[MAX_A], clip[MAX_A];
  vi phase[MAX_A];  // of row 0's element (DS where row 0 is absent)
  // results
  vf rate, motion_time[MAX_A], eff[MAX_A], w[MAX_A], neutral;
  vi bad, plays[MAX_A];
};

// quiet_step for the characters idx[0 .. nl) (nl <= W; the lanes past nl repeat idx[0]
// and are not written back).
void quiet_lanes(const Ctx& x, const Layout& L, const Dims& d, State& s, const Params& prm, Frame& out,
                 const int64_t* idx, int nl) {
  const int A = x.A, K = x.K, KB = (x.K + 7) / 8, C = x.lib.C, LL = x.lib.L;
  // Every pointer and offset in a local: the stores through the state's and the frame's
  // pointers would otherwise make the compiler reload them (no strict aliasing).
  float* const hot = s.hot; int32_t* const ints = s.ints; const int16_t* const rows = s.rows;
  const uint8_t* const codes = s.codes;
  const int64_t wh = L.width[B_hot], wi = L.width[B_ints], wr = L.width[B_rows], wc = L.width[B_codes];
  const int64_t oPr = L.offset[F_priority], oFo = L.offset[F_fade_out], oRa = L.offset[F_ramp],
                oSl = L.offset[F_slope], oSh = L.offset[F_share], oTp = L.offset[F_t_prev],
                oSp = L.offset[F_share_prev], oT0 = L.offset[F_tau0], oS0 = L.offset[F_seg0], oDu = L.offset[F_dur],
                oU = L.offset[F_u], oUe = L.offset[F_u_err], oNt = L.offset[F_neutral_tau], oCl = L.offset[F_clip],
                oAg = L.offset[F_age], oEl = L.offset[F_elem], oSt = L.offset[F_status], oPs = L.offset[F_present],
                oHp = L.offset[F_has_prev], oSu = L.offset[F_support_prev];
  const float* const lib_total = x.lib.l.total; const bool* const lib_cyclic = x.lib.l.cyclic;
  const float* const lib_tau0 = x.lib.l.clip_tau0; const int8_t* const lib_phases = x.lib.l.phases;
  const float* const rate_in = prm.rate;
  Lanes v;
  for (int l = 0; l < W; ++l) {  // gather
    const int64_t n = idx[l < nl ? l : 0];
    const float* h = hot + n * wh;
    const int32_t* in = ints + n * wi;
    const int16_t* el = rows + n * wr;
    const uint8_t* cd = codes + n * wc;
    v.rate_in[l] = rate_in[n];
    v.u[l] = h[oU]; v.u_err[l] = h[oUe]; v.ntau[l] = h[oNt];
    v.dur0[l] = h[oDu]; v.dur1[l] = h[oDu + 1];
    for (int i = 0; i < A; ++i) {
      v.priority[i][l] = h[oPr + i]; v.fade_out[i][l] = h[oFo + i];
      v.ramp[i][l] = h[oRa + i]; v.slope[i][l] = h[oSl + i];
      v.share0[i][l] = h[oSh + 2 * i]; v.share1[i][l] = h[oSh + 2 * i + 1];
      v.t_prev[i][l] = h[oTp + i]; v.share_prev[i][l] = h[oSp + i];
      v.tau0[i][l] = h[oT0 + i]; v.seg0[i][l] = h[oS0 + i];
      const int32_t clip = in[oCl + i];
      const int32_t cc = clampi(clip, 0, C - 1);  // Lib::c
      v.clip[i][l] = clip;
      v.total[i][l] = lib_total[cc];
      v.cyclic[i][l] = lib_cyclic[cc] ? -1 : 0;
      v.clip_tau0[i][l] = lib_tau0[cc];
      v.age[i][l] = in[oAg + i];
      v.status[i][l] = static_cast<int8_t>(cd[oSt + i]);
      const uint8_t p = cd[oPs + i * KB];
      v.present0[i][l] = (p & 1u) ? -1 : 0;
      v.present1[i][l] = (p & 2u) ? -1 : 0;
      v.has_prev[i][l] = cd[oHp + i] ? -1 : 0;
      v.phase[i][l] = (p & 1u) ? lib_phases[static_cast<int64_t>(cc) * LL + clampi(el[oEl + i * K], 0, LL - 1)]
                               : static_cast<int8_t>(DS);  // Lib::phase_at
    }
  }

  // sanitize_rate
  const vi absbits = reinterpret_cast<vi&>(v.rate_in) & 0x7fffffff;
  v.bad = ~((absbits < 0x7f800000) & (v.rate_in > 0.0f));
  const vf fixed = isnan_v(v.rate_in) ? splat(1.0f) : clip_v(v.rate_in, 1e-3f, 1e3f);
  const vf rate = v.bad ? fixed : v.rate_in;
  v.rate = rate;
  const float dt = x.dt;
  const vf left = rate * dt;
  // _advance_neutral. The cyclic wrap mod_(t, safe), safe > 0: for 0 <= t < 2 safe (-0
  // included) it is t, or t - safe where t >= safe (exact there: Sterbenz), as fmodf's exact
  // remainder; any other lane (negative, past two cycles, NaN) takes mod_ itself.
  const int32_t neutral = *x.lib.l.neutral;
  if (neutral < 0) {
    v.ntau = splat(0.0f);
  } else {
    const bool cyc = x.lib.cyclic(neutral);
    const float total = x.lib.total(neutral);
    const vf t = v.ntau + rate * dt;
    const float safe = total > 0.0f ? total : 1.0f;
    if (cyc) {
      const vi near = (t >= 0.0f) & (t < 2.0f * safe);
      v.ntau = t >= safe ? t - safe : t;
      for (int l = 0; l < W; ++l)
        if (!near[l]) v.ntau[l] = mod_(t[l], safe);
    } else {
      v.ntau = fmin_v(t, splat(total));
    }
  }
  // _advance_time (TwoSum), y = rate * dt + u_err
  const vf y = rate * dt + v.u_err;
  const vf h_real = left / rate;
  {
    const vf t = v.u + y;
    const vf bp = t - v.u;
    const vf err = (v.u - (t - bp)) + (y - bp);
    v.u = t;
    v.u_err = err;
  }
  for (int i = 0; i < A; ++i) {
    v.ramp[i] = clip_v(v.ramp[i] + v.slope[i] * h_real, 0.0f, 1.0f);
    const vi a1 = v.age[i] + 1;
    v.age[i] = a1 < AGE_MAX ? a1 : splati(AGE_MAX);
  }
  // evaluate: every slot's warp and activation (kept where it plays)
  const vf dc = v.dur0;
  const vf ue = fmin_v(v.u, dc);
  const vf safe = dc > 0.0f ? dc : splat(1.0f);
  const vf rcp = 1.0f / safe;
  const vf t3n = dc + v.dur1;
  for (int i = 0; i < A; ++i) {
    const vi st = v.status[i];
    const vi joined = (st == splati(ACTIVE)) | (st == splati(STOPPING)) | (st == splati(LEAVING));
    v.plays[i] = joined & v.present0[i];
    // _played
    const vf cl = clip_v(-v.seg0[i] * rcp + 1.0f, 0.0f, 1.0f);
    const vf played = v.share0[i] * cl;
    const vi hp = v.has_prev[i] & (v.seg0[i] <= 0.0f);
    const vi hn = v.present1[i] & (v.share1[i] > 0.0f);
    const vf yp = -v.share_prev[i];
    const vf dy20 = played - yp;
    // _step_kernel(t_prev, seg0, dc, dc + dur1, -share_prev, 0, played, played + share1)
    const vf t1 = v.seg0[i], t2 = dc;
    const vf t0 = hp ? v.t_prev[i] : t1;
    const vf y0 = hp ? yp : splat(0.0f);
    const vf t3 = hn ? t3n : t2;
    const vf y3 = hn ? played + v.share1[i] : played;
    const vf d0 = secant_v(t0, t1, y0, splat(0.0f), hp);
    const vf d1 = secant_v(t1, t2, splat(0.0f), played, splati(-1));
    const vf d2 = secant_v(t2, t3, played, y3, hn);
    const vf m1 = hp ? cardinal_v(t0, t2, dy20, d0, d1, x.tension) : d1;
    const vf m2 = hn ? cardinal_v(t1, t3, y3 - 0.0f, d1, d2, x.tension) : d1;
    // _hermite(ue, t1, t2, 0, played, m1, m2)
    const vf hdt = t2 - t1;
    const vf tc = ue < t1 ? t1 : (ue > t2 ? t2 : ue);
    const vf sx = hdt > 0.0f ? (tc - t1) / hdt : splat(1.0f);
    const vf r = 1.0f - sx;
    const vf h01 = sx * sx * (3.0f - 2.0f * sx);
    const vf h10 = sx * r * r;
    const vf h11 = -sx * sx * r;
    const vf rel = h01 * played + hdt * (h10 * m1 + h11 * m2);
    // _wrap_step
    const vf tau_in = v.tau0[i] + rel;
    const vf total = v.total[i];
    const vf safe_t = total > 0.0f ? total : splat(1.0f);
    const vi neg = tau_in < 0.0f;
    vf tw = neg ? tau_in + safe_t : (tau_in >= safe_t ? tau_in - safe_t : tau_in);
    tw = (~neg & (tw >= safe_t)) ? tw - safe_t : tw;
    const vf tau = v.cyclic[i] ? tw : fmin_v(tau_in, total);
    // _effective: activation_cap, then min(ramp, cap)
    const vf lft = total - tau;
    const vf fo = v.fade_out[i];
    const vf safe_f = fo > 0.0f ? fo : splat(1.0f);
    vf cap = fo > 0.0f ? lft / safe_f : (lft > 0.0f ? splat(1.0f) : splat(0.0f));
    cap = clip_v(cap, 0.0f, 1.0f);
    cap = v.cyclic[i] ? splat(1.0f) : cap;
    const vf eff = (joined & (st != splati(LEAVING))) ? fmin_v(v.ramp[i], cap) : splat(0.0f);
    v.motion_time[i] = v.plays[i] ? tau + v.clip_tau0[i] : splat(0.0f);
    v.eff[i] = v.plays[i] ? eff : splat(0.0f);
  }
  // layered_weights(priority, eff, plays): each slot's level sum (the playing slots of its
  // priority, in slot order), the first of each level, what the levels above leave. With
  // one slot playing, its level sum is its activation whatever its priority (a NaN one too),
  // as layered_weights' one-slot case.
  vf a[MAX_A], level_sum[MAX_A], take[MAX_A];
  vi rep[MAX_A];
  vi count = splati(0);
  for (int i = 0; i < A; ++i) {
    a[i] = v.plays[i] ? clip_v(v.eff[i], 0.0f, 1.0f) : splat(0.0f);
    count = count - v.plays[i];
  }
  const vi alone = count == 1;
  for (int i = 0; i < A; ++i) {
    vf sum = splat(0.0f);
    vi seen = splati(0);
    for (int j = 0; j < A; ++j) {
      const vi same = v.plays[j] & ((v.priority[j] == v.priority[i]) | (j == i ? alone : splati(0)));
      sum = same ? sum + a[j] : sum;
      if (j < i) seen = seen | same;
    }
    level_sum[i] = sum;
    take[i] = fmin_v(sum, splat(1.0f));
    rep[i] = ~seen;
  }
  vf total = splat(0.0f);
  for (int i = 0; i < A; ++i) {
    vf rem_before = splat(1.0f);
    for (int j = 0; j < A; ++j) {
      const vi above = v.plays[j] & rep[j] & (v.priority[j] > v.priority[i]);
      rem_before = above ? rem_before * (1.0f - take[j]) : rem_before;
    }
    const vf wi_ = rem_before * take[i] * a[i] / level_sum[i];
    v.w[i] = (v.plays[i] & (level_sum[i] > 0.0f)) ? wi_ : splat(0.0f);
    total = i == 0 ? v.w[0] : total + v.w[i];
  }
  v.neutral = clip_v(1.0f - total, 0.0f, 1.0f);

  // scatter: the state's clock, neutral time, ramps and ages; the frame
  const float ntau0 = neutral >= 0 ? x.lib.clip_tau0(neutral) : 0.0f;
  int32_t* const o_clip = out.clip; float* const o_mt = out.motion_time; float* const o_w = out.weight;
  float* const o_act = out.activation; int8_t* const o_ph = out.phase; int8_t* const o_st = out.status;
  bool* const o_jo = out.joined; bool* const o_dr = out.dropped;
  for (int l = 0; l < nl; ++l) {
    const int64_t n = idx[l];
    float* h = hot + n * wh;
    int32_t* in = ints + n * wi;
    h[oU] = v.u[l]; h[oUe] = v.u_err[l]; h[oNt] = v.ntau[l];
    bool pending = false;
    const int64_t na = n * A;
    for (int i = 0; i < A; ++i) {
      h[oRa + i] = v.ramp[i][l];
      in[oAg + i] = v.age[i][l];
      const int8_t st = static_cast<int8_t>(v.status[i][l]);
      o_clip[na + i] = v.plays[i][l] ? v.clip[i][l] : -1;
      o_mt[na + i] = v.motion_time[i][l];
      o_w[na + i] = v.w[i][l];
      o_act[na + i] = v.eff[i][l];
      o_ph[na + i] = static_cast<int8_t>(v.phase[i][l]);
      o_st[na + i] = st;
      o_jo[na + i] = false;
      o_dr[na + i] = false;
      pending = pending || st == PENDING;
    }
    out.neutral[n] = v.neutral[l];
    out.neutral_time[n] = neutral >= 0 ? v.ntau[l] + ntau0 : 0.0f;
    out.support[n] = static_cast<int8_t>(codes[n * wc + oSu]);
    out.rate[n] = v.rate[l];
    out.footsteps[n] = 0;
    out.pending[n] = pending;
    out.released[n] = false; out.clamped[n] = false; out.overflow[n] = false; out.cut[n] = false;
    out.stop_ignored[n] = false;
    out.rate_clamped[n] = v.bad[l] != 0;
    out.boundaries[n] = 0;
  }
}

// frame_one's test for the lanes: a live character (not spawned, not despawned) for which
// needs_full_step is false, its step read from the blocks.
inline bool is_quiet(const Ctx& x, const Layout& L, const Dims& d, const State& s, const Commands& cmd,
                     const Params& prm, int64_t n) {
  if (!s.alive[n] || (cmd.spawn && cmd.spawn[n]) || (cmd.despawn && cmd.despawn[n])) return false;
  const float* h = s.hot + n * L.width[B_hot];
  return !needs_full_step(x, h[L.offset[F_dur]], h[L.offset[F_u]], Cmd(cmd, d, n, false), prm.rate[n]);
}

}  // namespace

// _population.frame for characters [n0, n1): spawn (a reset), despawn (cleared, dead),
// dead columns untouched, then the full step (commands or a boundary) or the quiet step.
Layout make_layout(int A, int K) {
  Layout L{};
  const char* shapes[] = {
#define CS_SHAPE(name, T, shape, block) shape,
      CS_STATE_FIELDS(CS_SHAPE)
#undef CS_SHAPE
  };
  for (int f = 0; f < kFields; ++f) {
    const std::string code = shapes[f];
    int64_t size = code == "" ? 1 : code == "A" ? A : code == "2" ? 2 : code == "A2" ? 2 * A
                 : code == "AK" ? static_cast<int64_t>(A) * K : static_cast<int64_t>(A) * ((K + 7) / 8);
    L.offset[f] = L.width[kBlockOf[f]];
    L.width[kBlockOf[f]] += size;
  }
  L.width[B_alive] = 1;
  return L;
}

namespace {

// _population.frame for character n (``rec``: recording, the full step for every live one).
void frame_one(const Ctx& x, const Layout& L, const Dims& d, State& s, const Commands& cmd, Frame& out,
               const Params& prm, int64_t n, RC* rec) {
  Char c(s, L, d, n);
  c.rec = rec;
  if (rec) rec->clear_rows();
  Out o(out, d, n);
  bool spawn = cmd.spawn ? cmd.spawn[n] : false;
  bool gone = (cmd.despawn ? cmd.despawn[n] : false) && !spawn;
  bool live = (c.alive || spawn) && !gone;
  if (gone) {  // cleared, a dead frame that reports the dropped starts
    bool dropped[MAX_A];
    for (int i = 0; i < d.A; ++i) dropped[i] = c.status[i] == PENDING;
    init_state(x, c);
    _dead_frame(x, o, dropped);
    c.alive = false;
    return;
  }
  if (!live) {  // dead: the state does not change, the frame reports nothing
    _dead_frame(x, o, nullptr);
    return;
  }
  Cmd k(cmd, d, n, spawn);
  float rate = prm.rate[n];
  if (rec || needs_full_step(x, c.dur[0], c.u, k, rate))
    frame_step(x, c, k, rate, o);
  else
    quiet_step(x, c, rate, o);
  c.alive = true;
}

// frame_range's columns in blocks of this many: the block's dead frames are written
// field by field over the block (wide stores, and the live columns' outputs are then in
// the cache), and only its live columns are visited, from a list.
constexpr int64_t kColumnBlock = 256;
// How many live columns ahead their state rows are prefetched (a fragmented population's
// live columns are scattered: the hardware prefetcher does not follow them).
constexpr int kPrefetchAhead = 4;

// The columns of [b0, b1) that frame_one has to visit: alive, spawned or despawned (a
// dead column's frame is the dead frame and its state does not change), as offsets from
// b0 into ``cols``; returns their count. Branch-free (a random alive pattern mispredicts).
int live_columns(const State& s, const Commands& cmd, int64_t b0, int64_t b1, int32_t* cols) {
  int m = 0;
  for (int64_t n = b0; n < b1; ++n) {
    const bool visit = s.alive[n] | (cmd.spawn ? cmd.spawn[n] : false) | (cmd.despawn ? cmd.despawn[n] : false);
    cols[m] = static_cast<int32_t>(n - b0);
    m += visit ? 1 : 0;
  }
  return m;
}

// _dead_frame (dropped none) for every character of [b0, b1): clip -1, every other field
// 0 (DS, FREE and false are 0), one field at a time over the range.
void dead_frames(const Dims& d, Frame& f, int64_t b0, int64_t b1) {
  static_assert(DS == 0 && FREE == 0, "a dead frame's phase, status and support are zeros");
#define CS_DEAD_FILL(name, T, shape)                                                        \
  {                                                                                         \
    const int64_t w = *shape ? d.A : 1;                                                     \
    std::fill(f.name + b0 * w, f.name + b1 * w, static_cast<T>(std::string_view(#name) == "clip" ? -1 : 0)); \
  }
  CS_FRAME_FIELDS(CS_DEAD_FILL)
#undef CS_DEAD_FILL
}

// Prefetches every cache line of character n's row of a state block (for writing).
// Always inlined, as prefetch_column: GCC finds a function of prefetches alone free of side
// effects and drops its calls.
template <class T>
__attribute__((always_inline)) inline void prefetch_row(const T* block, int64_t width, int64_t n) {
  const char* p = reinterpret_cast<const char*>(block + n * width);
  const int64_t bytes = width * static_cast<int64_t>(sizeof(T));
  for (int64_t b = 0; b < bytes; b += 64) __builtin_prefetch(p + b, 1);
  __builtin_prefetch(p + bytes - 1, 1);
}

// Prefetches what frame_one reads of character n: its state rows, its rate and the
// commands the quiet path tests (reset, stop, start).
__attribute__((always_inline)) inline void prefetch_column(const Layout& L, const Dims& d, const State& s,
                                                           const Commands& cmd, const Params& prm, int64_t n) {
  prefetch_row(s.hot, L.width[B_hot], n);
  prefetch_row(s.cold, L.width[B_cold], n);
  prefetch_row(s.ints, L.width[B_ints], n);
  prefetch_row(s.rows, L.width[B_rows], n);
  prefetch_row(s.codes, L.width[B_codes], n);
  __builtin_prefetch(prm.rate + n);
  __builtin_prefetch(cmd.reset + n);
  __builtin_prefetch(cmd.stop + n * d.A);
  __builtin_prefetch(cmd.start + n * d.A);
}

Ctx make_ctx(const Dims& d, const Library& lib, const Params& prm) {
  return Ctx{Lib{lib, d.C, d.L}, d.A, d.K, *prm.idle_step, *prm.min_step, *prm.tension, *prm.dt,
             *prm.max_start_delay, *prm.join_vote, *prm.join_rate};
}

}  // namespace

void frame_range(const Dims& d, const Library& lib, const Params& prm, State& s, const Commands& cmd,
                 Frame& out, int64_t n0, int64_t n1) {
  const Ctx x = make_ctx(d, lib, prm);
  const Layout L = make_layout(d.A, d.K);
  const char* lanes = std::getenv("CROWDSYNC_FAST_LANES");
  const bool alone = lanes && std::string(lanes) == "0";  // every character alone (quiet_step: the lanes' reference)
  // Each block's live columns from its list (its dead frames written over the block first);
  // the quiet ones W at a time in lanes, in the order they come, the others alone.
  int32_t cols[kColumnBlock];
  int64_t idx[W];
  int nl = 0;
  for (int64_t b0 = n0; b0 < n1; b0 += kColumnBlock) {
    const int64_t b1 = std::min(n1, b0 + kColumnBlock);
    const int m = live_columns(s, cmd, b0, b1, cols);
    for (int j = 0; j < m && j < kPrefetchAhead; ++j) prefetch_column(L, d, s, cmd, prm, b0 + cols[j]);
    if (m < b1 - b0) dead_frames(d, out, b0, b1);
    for (int j = 0; j < m; ++j) {
      if (j + kPrefetchAhead < m) prefetch_column(L, d, s, cmd, prm, b0 + cols[j + kPrefetchAhead]);
      const int64_t n = b0 + cols[j];
      if (alone || !is_quiet(x, L, d, s, cmd, prm, n)) {
        frame_one(x, L, d, s, cmd, out, prm, n, nullptr);
      } else if ((idx[nl++] = n), nl == W) {
        quiet_lanes(x, L, d, s, prm, out, idx, nl);
        nl = 0;
      }
    }
  }
  if (nl > 0) quiet_lanes(x, L, d, s, prm, out, idx, nl);
}

void frame_range_record(const Dims& d, const Library& lib, const Params& prm, State& s, const Commands& cmd,
                        Frame& out, RecordState& rs, Records& rec, int64_t n0, int64_t n1) {
  const Ctx x = make_ctx(d, lib, prm);
  const Layout L = make_layout(d.A, d.K);
  for (int64_t n = n0; n < n1; ++n) {
    RC r(rs, rec, d, n, MAX_CROSSINGS + 1);
    frame_one(x, L, d, s, cmd, out, prm, n, &r);
  }
}

void current_record(const Dims& d, const Library& lib, State& s, RecordState& rs, Records& rec) {
  const Ctx x{Lib{lib, d.C, d.L}, d.A, d.K, 0.0f, 0.0f, 0.0f, 0.0f, 0, false, 0.0f};
  const Layout L = make_layout(d.A, d.K);
  for (int64_t n = 0; n < d.N; ++n) {
    RC r(rs, rec, d, n, 1);
    Char c(s, L, d, n);
    c.rec = &r;
    r.clear_rows();
    step_record(x, c, 0, c.u, false, false, 0.0f);
  }
}

}  // namespace cs
