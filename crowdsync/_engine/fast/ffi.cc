// Entry points of the compiled CPU frame: the XLA FFI custom call ``cs_frame`` (one call
// per frame, inside jit, in place on the donated state) and ``cs_frame_ptrs`` (the same
// frame on plain pointers, for ctypes), plus ``cs_layout`` (the buffer order, which the
// Python side reads instead of repeating it); the pose stage's custom call ``cs_pose``
// (pose.cc) with ``cs_pose_layout``; the constraint stage's ``cs_constraints``
// (constraints.cc) with ``cs_constraints_layout``; and ``cs_posed``, the two in one call.
#include <algorithm>
#include <atomic>
#include <cstring>
#include <string>
#include <thread>

#include "constraints.h"
#include "engine.h"
#include "pose.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

#define CS_COUNT(name, T, shape) +1
constexpr int kState = 0 CS_STATE_BLOCKS(CS_COUNT);  // the state's buffers are its blocks
constexpr int kCommands = 0 CS_COMMAND_FIELDS(CS_COUNT);
constexpr int kLibrary = 0 CS_LIBRARY_FIELDS(CS_COUNT);
constexpr int kParams = 0 CS_PARAM_FIELDS(CS_COUNT);
constexpr int kFrame = 0 CS_FRAME_FIELDS(CS_COUNT);
constexpr int kArgs = kState + kCommands + kLibrary + kParams;
constexpr int kRets = kState + kFrame;

// A field's position in its group, from the X-macro (so the order is written once).
#define CS_FIELD_NAME(name, T, shape) #name,
constexpr const char* kStateNames[] = {CS_STATE_BLOCKS(CS_FIELD_NAME)};
constexpr const char* kLibraryNames[] = {CS_LIBRARY_FIELDS(CS_FIELD_NAME)};
constexpr bool Same(const char* a, const char* b) { return *a == *b && (*a == 0 || Same(a + 1, b + 1)); }
template <int N> constexpr int IndexOf(const char* const (&names)[N], const char* name) {
  for (int i = 0; i < N; ++i)
    if (Same(names[i], name)) return i;
  return -1;
}

#define CS_NAME(name, T, shape) #name ":" #T ":" shape ","
#define CS_STORED(name, T, shape, block) #name ":" #T ":" shape ":" #block ","
const char kLayout[] = "state=" CS_STATE_BLOCKS(CS_NAME) ";commands=" CS_COMMAND_FIELDS(CS_NAME)
    ";library=" CS_LIBRARY_FIELDS(CS_NAME) ";params=" CS_PARAM_FIELDS(CS_NAME)
    ";frame=" CS_FRAME_FIELDS(CS_NAME) ";storage=" CS_STATE_FIELDS(CS_STORED);

// The ints block holds only per-slot fields (so A is its width over their count), the
// rows block only elem [A, K] (so K is its width over A).
#define CS_COUNT_INTS(name, T, shape, block) +(cs::B_##block == cs::B_ints ? 1 : 0)
constexpr int kIntsPerSlot = 0 CS_STATE_FIELDS(CS_COUNT_INTS);

#define CS_ASSIGN(name, T, shape) v.name = static_cast<T*>(p[i++]);
template <class V> void State_(V& v, void* const* p) { int i = 0; CS_STATE_BLOCKS(CS_ASSIGN) }
template <class V> void Commands_(V& v, void* const* p) { int i = 0; CS_COMMAND_FIELDS(CS_ASSIGN) }
template <class V> void Library_(V& v, void* const* p) { int i = 0; CS_LIBRARY_FIELDS(CS_ASSIGN) }
template <class V> void Params_(V& v, void* const* p) { int i = 0; CS_PARAM_FIELDS(CS_ASSIGN) }
template <class V> void Frame_(V& v, void* const* p) { int i = 0; CS_FRAME_FIELDS(CS_ASSIGN) }
template <class V> void RecordState_(V& v, void* const* p) { int i = 0; CS_RECORD_STATE_FIELDS(CS_ASSIGN) }
template <class V> void Records_(V& v, void* const* p) { int i = 0; CS_RECORD_FIELDS(CS_ASSIGN) }

const char kRecordLayout[] = "record_state=" CS_RECORD_STATE_FIELDS(CS_NAME) ";records=" CS_RECORD_FIELDS(CS_NAME);

cs::Dims DimsOf(const int64_t* dims) {
  return cs::Dims{dims[0], static_cast<int>(dims[1]), static_cast<int>(dims[2]), static_cast<int>(dims[3]),
                  static_cast<int>(dims[4])};
}

// The frame's views on its buffers: ``in`` state, commands, library, params (cs_layout
// order); ``out`` state (stepped there), frame.
void BindFrame(void* const* in, void* const* out, cs::State& s, cs::Commands& c, cs::Library& l, cs::Params& p,
               cs::Frame& f) {
  State_(s, out);
  Commands_(c, in + kState);
  Library_(l, in + kState + kCommands);
  Params_(p, in + kState + kCommands + kLibrary);
  Frame_(f, out + kState);
}

// Characters per task when the frame is split over XLA's intra-op threads: below this a
// thread's start costs more than it saves. Characters are independent, so the split does
// not change a single bit of the results.
constexpr int64_t kPerTask = 4096;

// Runs ``range(n0, n1)`` over the characters [0, n), on the calling thread and up to
// ``pool``'s threads (at least ``per_task`` characters each): in chunks taken in turn from
// a shared counter, about eight per thread, so that the threads end together however the
// work lies over the columns (a population's live columns first, a busy stretch). Below
// ``2 per_task`` characters, or without a pool, one call on this thread.
template <class Range>
void Split(ffi::ThreadPool* pool, int64_t n, int64_t per_task, const Range& range) {
  const int64_t tasks = pool ? std::min<int64_t>(pool->num_threads(), n / per_task) : 1;
  if (tasks <= 1) {
    range(int64_t{0}, n);
    return;
  }
  const int64_t chunk = std::max<int64_t>(per_task / 4, (n + 8 * tasks - 1) / (8 * tasks));
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> left{tasks - 1};
  auto work = [&] {
    for (int64_t n0; (n0 = next.fetch_add(chunk, std::memory_order_relaxed)) < n;)
      range(n0, std::min(n, n0 + chunk));
  };
  for (int64_t t = 1; t < tasks; ++t)
    pool->Schedule([&] {
      work();
      left.fetch_sub(1, std::memory_order_release);
    });
  work();
  while (left.load(std::memory_order_acquire) > 0) std::this_thread::yield();
}

// ``in``: state, commands, library, params (cs_layout order); ``out``: state, frame. The
// state is stepped in ``out`` (copied from ``in`` first unless they are the same buffers).
// ``pool`` (may be null): XLA's intra-op thread pool, the frame split over its threads.
void Run(const cs::Dims& d, void* const* in, void* const* out, const size_t* state_bytes,
         ffi::ThreadPool* pool = nullptr) {
  for (int i = 0; i < kState; ++i)
    if (in[i] != out[i]) std::memcpy(out[i], in[i], state_bytes[i]);
  cs::State s; cs::Commands c; cs::Library l; cs::Params p; cs::Frame f;
  BindFrame(in, out, s, c, l, p, f);
  Split(pool, d.N, kPerTask, [&](int64_t n0, int64_t n1) { cs::frame_range(d, l, p, s, c, f, n0, n1); });
}

// One call's buffers: the arguments' and results' data, and the arguments' first D
// dimensions, element counts and byte sizes (each handler reads what it needs).
template <int NA, int NR, int D>
struct Buffers {
  void* in[NA];
  void* out[NR];
  int64_t dim[NA][D] = {};
  int64_t count[NA] = {};
  size_t bytes[NA] = {};
};

// Fills ``b`` from a call's buffers, or says why not (``name``: the call, for the message).
template <int NA, int NR, int D>
ffi::Error Gather(const char* name, ffi::RemainingArgs& args, ffi::RemainingRets& rets, Buffers<NA, NR, D>& b) {
  if (args.size() != NA || rets.size() != NR)
    return ffi::Error::InvalidArgument(std::string(name) + ": " + std::to_string(args.size()) + " arguments and " +
                                       std::to_string(rets.size()) + " results, expected " + std::to_string(NA) +
                                       " and " + std::to_string(NR));
  for (int i = 0; i < NA; ++i) {
    auto a = args.get<ffi::AnyBuffer>(i);
    if (a.has_error()) return a.error();
    b.in[i] = a->untyped_data();
    auto dims = a->dimensions();
    for (size_t k = 0; k < dims.size() && k < D; ++k) b.dim[i][k] = dims[k];
    b.count[i] = static_cast<int64_t>(a->element_count());
    b.bytes[i] = a->size_bytes();
  }
  for (int i = 0; i < NR; ++i) {
    auto r = rets.get<ffi::AnyBuffer>(i);
    if (r.has_error()) return r.error();
    b.out[i] = (*r)->untyped_data();
  }
  return ffi::Error::Success();
}

ffi::Error FrameImpl(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::RemainingRets rets) {
  Buffers<kArgs, kRets, 3> b;
  if (ffi::Error e = Gather("cs_frame", args, rets, b); e.failure()) return e;
  const auto& dim = b.dim;
  // N from the ints block [N, 3A], A from its width, K from the rows block [N, A K], C
  // and L from the library's phases [C, L].
  constexpr int ints = IndexOf(kStateNames, "ints"), rows = IndexOf(kStateNames, "rows");
  constexpr int phases = kState + kCommands + IndexOf(kLibraryNames, "phases");
  static_assert(ints >= 0 && rows >= 0 && phases >= kState + kCommands && kIntsPerSlot > 0,
                "the dimensions are read from the ints and rows blocks and library.phases");
  const int A = static_cast<int>(dim[ints][1] / kIntsPerSlot);
  cs::Dims d{dim[ints][0], A, A > 0 ? static_cast<int>(dim[rows][1] / A) : 0,
             static_cast<int>(dim[phases][0]), static_cast<int>(dim[phases][1])};
  if (d.A > cs::MAX_A || d.K > cs::MAX_K)
    return ffi::Error::InvalidArgument("cs_frame: slots " + std::to_string(d.A) + " / window rows " +
                                       std::to_string(d.K) + " exceed the compiled bounds " +
                                       std::to_string(cs::MAX_A) + " / " + std::to_string(cs::MAX_K));
  Run(d, b.in, b.out, b.bytes, &pool);
  return ffi::Error::Success();
}


// --- the pose stage ---------------------------------------------------------------------------

#define CS_POSE_COUNT(name, T) +1
constexpr int kPoseRig = 0 CS_POSE_RIG(CS_POSE_COUNT);
constexpr int kPoseArgs = kPoseRig + 0 CS_POSE_INPUTS(CS_POSE_COUNT);
constexpr int kPoseRets = 0 CS_POSE_OUTPUTS(CS_POSE_COUNT);
#define CS_POSE_NAME(name, T) #name ":" #T ","
const char kPoseLayout[] = "rig=" CS_POSE_RIG(CS_POSE_NAME) ";inputs=" CS_POSE_INPUTS(CS_POSE_NAME)
    ";outputs=" CS_POSE_OUTPUTS(CS_POSE_NAME);
#define CS_POSE_ASSIGN(name, T) v.name = static_cast<const T*>(p[i++]);
#define CS_POSE_ASSIGN_OUT(name, T) v.name = static_cast<T*>(p[i++]);
void PoseRig_(cs::PoseRig& v, void* const* p) { int i = 0; CS_POSE_RIG(CS_POSE_ASSIGN) }
void PoseInputs_(cs::PoseInputs& v, void* const* p) { int i = 0; CS_POSE_INPUTS(CS_POSE_ASSIGN) }
void PoseOutputs_(cs::PoseOutputs& v, void* const* p) { int i = 0; CS_POSE_OUTPUTS(CS_POSE_ASSIGN_OUT) }

// Characters per task of the pose stage (a character costs about a microsecond).
constexpr int64_t kPosePerTask = 512;

// The pose call's views on its buffers (``in``: rig, inputs; ``out``: outputs; ``dim``: the
// inputs' first two dimensions), or why not.
ffi::Error BindPose(void* const* in, void* const* out, const int64_t (*dim)[2], int32_t refine, int32_t given,
                    cs::PoseDims& d, cs::PoseRig& rig, cs::PoseInputs& pin, cs::PoseOutputs& pout) {
  // N, A from clip [N, A]; C from num_frames [C]; R from table [R, 2, 4, J]; J from offsets [3, J].
  constexpr int kClip = kPoseRig + 6, kTable = 0, kFrames = 2, kOffsets = 6;
  d = cs::PoseDims{dim[kClip][0], static_cast<int>(dim[kClip][1]), static_cast<int>(dim[kOffsets][1]),
                   dim[kFrames][0], dim[kFrames][0] > 0 ? dim[kTable][0] / dim[kFrames][0] : 0, refine, given != 0};
  if (d.A + 1 > cs::POSE_MAX_K || d.J > cs::POSE_MAX_J || d.J < 1 || d.C < 1 || d.Fmax * d.C != dim[kTable][0] ||
      refine < 0)
    return ffi::Error::InvalidArgument("cs_pose: slots " + std::to_string(d.A) + ", joints " + std::to_string(d.J) +
                                       ", clips " + std::to_string(d.C) + ", table rows " +
                                       std::to_string(dim[kTable][0]) + ", refine " + std::to_string(refine) +
                                       ": the compiled pose holds at most " + std::to_string(cs::POSE_MAX_K - 1) +
                                       " slots and " + std::to_string(cs::POSE_MAX_J) + " joints");
  PoseRig_(rig, in);
  PoseInputs_(pin, in + kPoseRig);
  PoseOutputs_(pout, out);
  return ffi::Error::Success();
}

ffi::Error PoseImpl(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::RemainingRets rets, int32_t refine,
                    int32_t given) {
  Buffers<kPoseArgs, kPoseRets, 2> b;
  if (ffi::Error e = Gather("cs_pose", args, rets, b); e.failure()) return e;
  cs::PoseDims d; cs::PoseRig rig; cs::PoseInputs pin; cs::PoseOutputs pout;
  if (ffi::Error e = BindPose(b.in, b.out, b.dim, refine, given, d, rig, pin, pout); e.failure()) return e;
  Split(&pool, d.N, kPosePerTask, [&](int64_t n0, int64_t n1) { cs::pose_range(d, rig, pin, pout, n0, n1); });
  return ffi::Error::Success();
}

// --- the constraint stage ---------------------------------------------------------------------

#define CS_CONS_COUNT(name, T) +1
#define CS_CONS_COUNT_PARAM(name) +1
constexpr int kConsState = 0 CS_CONS_STATE(CS_CONS_COUNT);
constexpr int kConsArgs = kConsState + 0 CS_CONS_INPUTS(CS_CONS_COUNT);
constexpr int kConsRets = kConsState + 0 CS_CONS_OUTPUTS(CS_CONS_COUNT);
constexpr int kConsParams = 0 CS_CONS_PARAMS(CS_CONS_COUNT_PARAM);
#define CS_CONS_NAME(name, T) #name ":" #T ","
#define CS_CONS_PARAM_NAME(name) #name ","
const char kConsLayout[] = "state=" CS_CONS_STATE(CS_CONS_NAME) ";inputs=" CS_CONS_INPUTS(CS_CONS_NAME)
    ";outputs=" CS_CONS_OUTPUTS(CS_CONS_NAME) ";params=" CS_CONS_PARAMS(CS_CONS_PARAM_NAME);
#define CS_CONS_ASSIGN(name, T) v.name = static_cast<const T*>(p[i++]);
#define CS_CONS_ASSIGN_OUT(name, T) v.name = static_cast<T*>(p[i++]);
#define CS_CONS_ASSIGN_PARAM(name) v.name = p[i++];
void ConsStateIn_(cs::ConsStateIn& v, void* const* p) { int i = 0; CS_CONS_STATE(CS_CONS_ASSIGN) }
void ConsStateOut_(cs::ConsStateOut& v, void* const* p) { int i = 0; CS_CONS_STATE(CS_CONS_ASSIGN_OUT) }
void ConsInputs_(cs::ConsInputs& v, void* const* p) { int i = 0; CS_CONS_INPUTS(CS_CONS_ASSIGN) }
void ConsOutputs_(cs::ConsOutputs& v, void* const* p) { int i = 0; CS_CONS_OUTPUTS(CS_CONS_ASSIGN_OUT) }
void ConsParams_(cs::ConsParams& v, const float* p) { int i = 0; CS_CONS_PARAMS(CS_CONS_ASSIGN_PARAM) }

// Characters per task of the constraint stage (a character costs a fraction of a microsecond).
constexpr int64_t kConsPerTask = 1024;

// One constraint call's views on its buffers (``in``: state, inputs; ``out``: state, outputs),
// for ``n`` characters of ``j`` joints, ``nparams`` parameters and ``nl`` leg joints; or why not.
ffi::Error BindConstraints(void* const* in, void* const* out, int64_t n, int j, int64_t nparams, int64_t nl,
                           cs::ConsDims& d, cs::ConsLegs& legs, cs::ConsParams& prm, cs::ConsStateIn& sin,
                           cs::ConsInputs& cin, cs::ConsStateOut& sout, cs::ConsOutputs& cout) {
  // The parameters [kConsParams]; the legs [8 + 2 P].
  constexpr int kParamsBuf = kConsState + 4, kLegs = kConsState + 5;
  d = cs::ConsDims{n, j};
  const int P = static_cast<int>((nl - 8) / 2);
  if (nparams != kConsParams || nl < 12 || (nl - 8) % 2 != 0 || P > cs::CONS_MAX_FOOT)
    return ffi::Error::InvalidArgument("cs_constraints: " + std::to_string(nparams) + " parameters (expected " +
                                       std::to_string(kConsParams) + "), legs of " + std::to_string(nl) +
                                       " joints (expected 8 + 2 P, 2 <= P <= " + std::to_string(cs::CONS_MAX_FOOT) + ")");
  const int32_t* lj = static_cast<const int32_t*>(in[kLegs]);
  for (int64_t i = 0; i < nl; ++i)
    if (lj[i] < 0 || lj[i] >= d.J)
      return ffi::Error::InvalidArgument("cs_constraints: leg joint " + std::to_string(lj[i]) + " outside the " +
                                         std::to_string(d.J) + " joints");
  for (int s = 0; s < 2; ++s)
    legs.hip[s] = lj[s], legs.knee[s] = lj[2 + s], legs.ankle[s] = lj[4 + s], legs.toe[s] = lj[6 + s];
  legs.P = P;
  legs.foot = lj + 8;
  ConsParams_(prm, static_cast<const float*>(in[kParamsBuf]));
  ConsStateIn_(sin, in);
  ConsInputs_(cin, in + kConsState);
  ConsStateOut_(sout, out);
  ConsOutputs_(cout, out + kConsState);
  return ffi::Error::Success();
}

ffi::Error ConstraintsImpl(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::RemainingRets rets) {
  Buffers<kConsArgs, kConsRets, 2> b;
  if (ffi::Error e = Gather("cs_constraints", args, rets, b); e.failure()) return e;
  // N, J from positions [N, J, 3].
  constexpr int kPositions = kConsState, kParamsBuf = kConsState + 4, kLegs = kConsState + 5;
  cs::ConsDims d; cs::ConsLegs legs; cs::ConsParams prm;
  cs::ConsStateIn sin; cs::ConsInputs cin; cs::ConsStateOut sout; cs::ConsOutputs cout;
  if (ffi::Error e = BindConstraints(b.in, b.out, b.dim[kPositions][0], static_cast<int>(b.dim[kPositions][1]),
                                     b.count[kParamsBuf], b.count[kLegs], d, legs, prm, sin, cin, sout, cout);
      e.failure())
    return e;
  Split(&pool, d.N, kConsPerTask,
        [&](int64_t n0, int64_t n1) { cs::constraints_range(d, legs, prm, sin, cin, sout, cout, n0, n1); });
  return ffi::Error::Success();
}

// --- the posed stage: the pose and the constraints of a frame in one call ----------------------

// The arguments: the pose call's (rig, inputs), the constraint state, then the constraint
// inputs but the positions (the pose's, passed on inside); the results: the pose's outputs,
// then the constraint call's (state, outputs). Each chunk of characters is posed, then
// constrained while its positions are still in the cache.
constexpr int kPosedArgs = kPoseArgs + kConsArgs - 1;
// Characters posed before they are constrained (their positions, 18 joints: 14 kB, stay in
// the L1 / L2 cache between the two).
constexpr int64_t kPosedBlock = 64;
constexpr int kPosedRets = kPoseRets + kConsRets;

ffi::Error PosedImpl(ffi::ThreadPool pool, ffi::RemainingArgs args, ffi::RemainingRets rets, int32_t refine,
                     int32_t given) {
  Buffers<kPosedArgs, kPosedRets, 2> b;
  if (ffi::Error e = Gather("cs_posed", args, rets, b); e.failure()) return e;
  cs::PoseDims pd; cs::PoseRig rig; cs::PoseInputs pin; cs::PoseOutputs pout;
  if (ffi::Error e = BindPose(b.in, b.out, b.dim, refine, given, pd, rig, pin, pout); e.failure()) return e;
  // The constraint call's buffers in its order: the positions are the pose's output.
  constexpr int kPositions = kConsState;
  void* cin_[kConsArgs];
  for (int i = 0; i < kConsArgs; ++i)
    cin_[i] = i < kPositions ? b.in[kPoseArgs + i] : i == kPositions ? b.out[0] : b.in[kPoseArgs + i - 1];
  const int64_t np = b.count[kPoseArgs + kConsState + 3], nl = b.count[kPoseArgs + kConsState + 4];
  cs::ConsDims d; cs::ConsLegs legs; cs::ConsParams prm;
  cs::ConsStateIn sin; cs::ConsInputs cin; cs::ConsStateOut sout; cs::ConsOutputs cout;
  if (ffi::Error e = BindConstraints(cin_, b.out + kPoseRets, pd.N, pd.J, np, nl, d, legs, prm, sin, cin, sout, cout);
      e.failure())
    return e;
  Split(&pool, pd.N, kPosePerTask, [&](int64_t n0, int64_t n1) {
    for (int64_t c0 = n0; c0 < n1; c0 += kPosedBlock) {
      const int64_t c1 = std::min(n1, c0 + kPosedBlock);
      cs::pose_range(pd, rig, pin, pout, c0, c1);
      cs::constraints_range(d, legs, prm, sin, cin, sout, cout, c0, c1);
    }
  });
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(cs_frame, FrameImpl,
                              ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().RemainingArgs().RemainingRets());
// The pose call's binding (cs_pose, cs_posed): the buffers, then its two attributes.
static auto PoseBinding() {
  return ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().RemainingArgs().RemainingRets().Attr<int32_t>("refine").Attr<int32_t>(
      "given");
}
XLA_FFI_DEFINE_HANDLER_SYMBOL(cs_pose, PoseImpl, PoseBinding());
XLA_FFI_DEFINE_HANDLER_SYMBOL(cs_constraints, ConstraintsImpl,
                              ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().RemainingArgs().RemainingRets());
XLA_FFI_DEFINE_HANDLER_SYMBOL(cs_posed, PosedImpl, PoseBinding());

extern "C" {

const char* cs_layout() { return kLayout; }

// The pose call's buffer order (pose.h's X-macros), which the Python side reads.
const char* cs_pose_layout() { return kPoseLayout; }

// The constraint call's buffer order and its parameters' (constraints.h's X-macros).
const char* cs_constraints_layout() { return kConsLayout; }

// The codes and limits this library was compiled with, "NAME=value;..." (CS_CONSTANTS of
// the generated codes.h, each value read from the compiled symbol): the loader compares
// them with the Python codes and refuses a library whose values differ.
const char* cs_constants() {
  static const std::string text = [] {
    std::string t;
#define CS_CONSTANT_TEXT(name, symbol) t += std::string(name) + "=" + std::to_string(static_cast<long long>(symbol)) + ";";
    CS_CONSTANTS(CS_CONSTANT_TEXT)
#undef CS_CONSTANT_TEXT
    return t;
  }();
  return text.c_str();
}

// The same frame on plain pointers (ctypes): ``dims`` = N, A, K, C, L; the state is
// stepped in place in ``out`` (``out[i] == in[i]`` for the state fields).
int cs_frame_ptrs(void* const* in, void* const* out, const int64_t* dims) {
  cs::Dims d = DimsOf(dims);
  if (d.A > cs::MAX_A || d.K > cs::MAX_K) return 1;
  size_t bytes[kState] = {};
  for (int i = 0; i < kState; ++i)
    if (in[i] != out[i]) return 2;
  Run(d, in, out, bytes);
  return 0;
}


// Recording (synchronize's timelines): the order of the recording fields and the records.
const char* cs_record_layout() { return kRecordLayout; }

// cs_frame_ptrs with recording: ``rs`` the recording fields (cs_record_layout's
// record_state, stepped in place), ``rec`` the frame's step records ([N, R] and [N, R, A],
// R = MAX_CROSSINGS + 1). One thread.
int cs_frame_record_ptrs(void* const* in, void* const* out, void* const* rs, void* const* rec,
                         const int64_t* dims) {
  cs::Dims d = DimsOf(dims);
  if (d.A > cs::MAX_A || d.K > cs::MAX_K) return 1;
  for (int i = 0; i < kState; ++i)
    if (in[i] != out[i]) return 2;
  cs::State s; cs::Commands c; cs::Library l; cs::Params p; cs::Frame f; cs::RecordState r; cs::Records o;
  BindFrame(in, out, s, c, l, p, f);
  RecordState_(r, rs);
  Records_(o, rec);
  cs::frame_range_record(d, l, p, s, c, f, r, o, 0, d.N);
  return 0;
}

// The record of each character's current step as it stands (duration u) into ``rec``
// (one row: [N, 1], [N, 1, A]); ``in`` as cs_frame_ptrs's (the commands and parameters unread).
int cs_current_record(void* const* in, void* const* rs, void* const* rec, const int64_t* dims) {
  cs::Dims d = DimsOf(dims);
  if (d.A > cs::MAX_A || d.K > cs::MAX_K) return 1;
  cs::State s; cs::Library l; cs::RecordState r; cs::Records o;
  State_(s, const_cast<void* const*>(in));
  Library_(l, in + kState + kCommands);
  RecordState_(r, rs);
  Records_(o, rec);
  cs::current_record(d, l, s, r, o);
  return 0;
}
}
