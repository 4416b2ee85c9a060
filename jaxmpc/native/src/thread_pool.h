// One process-wide pool of worker threads for the batch loops of the FFI handlers
// (qp_solve_ffi.cc, qp_check_ffi.cc, condense.cc). Under jax.vmap XLA calls a handler once with
// the whole batch ("broadcast_all"); `parallel_for` splits the batch into contiguous chunks, one
// task per chunk, runs them on the pool and on the calling thread, and returns when all of
// them are done.
//
// * Size: the threads that work on one batch, the calling thread included. By default the
//   process's CPU affinity (sched_getaffinity on Linux, std::thread::hardware_concurrency
//   elsewhere), or JAXMPC_NATIVE_THREADS (an integer >= 1, read at first use); at run time
//   jaxmpc_native_set_threads(n) (n >= 1; 0: back to that default). Workers are started
//   lazily, as many as a batch can use (never more than size - 1), and never stopped: the
//   pool is leaked at exit (its threads wait on a condition variable; nothing is destroyed
//   under them).
// * Chunks: min(size, ceil(count / min_chunk)); one chunk (a batch of 1, a pool of 1, a call
//   from a pool worker: no nested parallelism) runs inline on the calling thread, without a
//   lock or an allocation.
// * Every chunk signals its completion, whatever it does (an exception is caught and makes
//   `parallel_for` return false); each submitter waits only for its own chunks and runs those
//   still queued itself, so concurrent submitters (XLA running two programs at once) neither
//   deadlock nor wait for each other's work.
// * Results do not depend on the number of threads as long as `f(begin, end)` treats every
//   index independently with per-thread workspaces (thread_local), as both handlers do.

#pragma once

#include <cstdint>

#if defined(_WIN32)
#define JAXMPC_EXPORT __declspec(dllexport)
#else
#define JAXMPC_EXPORT __attribute__((visibility("default")))
#endif

extern "C" {
// Sets the pool's size (n >= 1) or restores the default (n = 0); returns the size now in
// effect, or -1 (nothing changed) for n < 0.
JAXMPC_EXPORT int jaxmpc_native_set_threads(int n);
// The size in effect (>= 1).
JAXMPC_EXPORT int jaxmpc_native_get_threads(void);
}

namespace jaxmpc {
namespace pool {

using ChunkFn = void (*)(void* ctx, int64_t begin, int64_t end);

// Runs fn(ctx, begin, end) over contiguous chunks covering [0, count) (at least min_chunk
// indices a chunk, or one chunk per thread, whichever gives fewer chunks). False where a
// chunk threw.
bool run(int64_t count, int64_t min_chunk, ChunkFn fn, void* ctx);

}  // namespace pool

// `f(begin, end)` over chunks of [0, count) (pool::run); `f` must outlive the call.
template <typename F>
bool parallel_for(int64_t count, int64_t min_chunk, F& f) {
  return pool::run(
      count, min_chunk, [](void* ctx, int64_t b, int64_t e) { (*static_cast<F*>(ctx))(b, e); },
      &f);
}

}  // namespace jaxmpc
