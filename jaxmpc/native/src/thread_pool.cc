// The process-wide pool of thread_pool.h.

#include "thread_pool.h"

#include <atomic>
#include <cerrno>
#include <climits>
#include <condition_variable>
#include <cstdlib>
#include <deque>
#include <mutex>
#include <thread>
#include <vector>

#if defined(__linux__)
#include <sched.h>
#endif

namespace jaxmpc {
namespace pool {
namespace {

// The CPUs this process may run on (its affinity mask), at least 1.
int affinity_threads() {
#if defined(__linux__)
  for (int cpus = 1024; cpus <= (1 << 20); cpus *= 2) {  // masks beyond CPU_SETSIZE too
    cpu_set_t* set = CPU_ALLOC(cpus);
    if (set == nullptr) break;
    const size_t size = CPU_ALLOC_SIZE(cpus);
    CPU_ZERO_S(size, set);
    const int rc = sched_getaffinity(0, size, set);
    const int count = rc == 0 ? CPU_COUNT_S(size, set) : 0;
    CPU_FREE(set);
    if (rc == 0) {
      if (count > 0) return count;
      break;
    }
    if (errno != EINVAL) break;  // EINVAL: the mask is too small for the kernel's
  }
#endif
  const unsigned h = std::thread::hardware_concurrency();
  return h > 0 && h <= INT_MAX ? static_cast<int>(h) : 1;
}

// JAXMPC_NATIVE_THREADS as an integer >= 1, or 0 where unset or not such an integer.
int env_threads() {
  const char* s = std::getenv("JAXMPC_NATIVE_THREADS");
  if (s == nullptr || *s == '\0') return 0;
  char* end = nullptr;
  errno = 0;
  const long v = std::strtol(s, &end, 10);
  while (*end == ' ' || *end == '\t' || *end == '\n') ++end;
  if (errno != 0 || end == s || *end != '\0' || v < 1 || v > INT_MAX) return 0;
  return static_cast<int>(v);
}

int default_threads() {
  static const int d = [] {
    const int e = env_threads();
    return e > 0 ? e : affinity_threads();
  }();
  return d;
}

std::atomic<int> requested{0};  // 0: the default
thread_local bool in_worker = false;

int current_threads() {
  const int r = requested.load(std::memory_order_relaxed);
  return r > 0 ? r : default_threads();
}

// One submitter's batch, on its stack: it returns only once `remaining` is 0, and the last
// chunk decrements it and notifies under `mu`, so no worker touches it after that.
struct Job {
  ChunkFn fn;
  void* ctx;
  std::mutex mu;
  std::condition_variable done;
  int64_t remaining;
  bool failed = false;
};

struct Task {
  Job* job;
  int64_t begin, end;
};

void run_task(const Task& t) {
  bool ok = true;
  try {
    t.job->fn(t.job->ctx, t.begin, t.end);
  } catch (...) {
    ok = false;
  }
  std::lock_guard<std::mutex> lock(t.job->mu);
  if (!ok) t.job->failed = true;
  if (--t.job->remaining == 0) t.job->done.notify_all();
}

class Pool {
 public:
  // Queues the tasks (starting workers up to `workers`), wakes as many workers and returns
  // how many were queued: all but where the queue could not grow (the submitter runs the
  // others itself).
  int64_t submit(const Task* tasks, int64_t k, int workers) {
    int64_t queued = 0;
    {
      std::lock_guard<std::mutex> lock(mu_);
      while (static_cast<int>(threads_.size()) < workers) {
        try {
          threads_.emplace_back([this] { loop(); });
        } catch (...) {  // no more threads: the submitter runs what the workers don't
          break;
        }
      }
      try {
        for (; queued < k; ++queued) queue_.push_back(tasks[queued]);
      } catch (...) {
      }
    }
    for (int64_t i = 0; i < queued; ++i) ready_.notify_one();
    return queued;
  }

  // One of `job`'s tasks still queued (the newest), removed; false where none is.
  bool take(Job* job, Task* out) {
    std::lock_guard<std::mutex> lock(mu_);
    for (auto it = queue_.rbegin(); it != queue_.rend(); ++it)
      if (it->job == job) {
        *out = *it;
        queue_.erase(std::next(it).base());
        return true;
      }
    return false;
  }

 private:
  void loop() {
    in_worker = true;
    std::unique_lock<std::mutex> lock(mu_);
    for (;;) {
      ready_.wait(lock, [this] { return !queue_.empty(); });
      const Task t = queue_.front();
      queue_.pop_front();
      lock.unlock();
      run_task(t);
      lock.lock();
    }
  }

  std::mutex mu_;
  std::condition_variable ready_;
  std::deque<Task> queue_;
  std::vector<std::thread> threads_;
};

Pool& instance() {
  static Pool* p = new Pool();  // leaked: its threads outlive static destruction safely
  return *p;
}

}  // namespace

bool run(int64_t count, int64_t min_chunk, ChunkFn fn, void* ctx) {
  if (count <= 0) return true;
  if (min_chunk < 1) min_chunk = 1;
  const int threads = in_worker ? 1 : current_threads();
  const int64_t by_size = (count + min_chunk - 1) / min_chunk;
  const int64_t chunks = by_size < threads ? by_size : threads;
  if (chunks <= 1) {
    try {
      fn(ctx, 0, count);
    } catch (...) {
      return false;
    }
    return true;
  }
  // Chunk c covers [c count / chunks, (c + 1) count / chunks): sizes differ by at most 1.
  auto bound = [&](int64_t c) { return c * count / chunks; };
  Job job;
  job.fn = fn;
  job.ctx = ctx;
  job.remaining = chunks;
  std::vector<Task> tasks;
  try {
    tasks.reserve(chunks - 1);
  } catch (...) {  // out of memory: the serial loop
    job.remaining = 1;
    run_task({&job, 0, count});
    return !job.failed;
  }
  for (int64_t c = 1; c < chunks; ++c) tasks.push_back({&job, bound(c), bound(c + 1)});
  Pool& p = instance();
  const int64_t queued = p.submit(tasks.data(), chunks - 1, static_cast<int>(chunks - 1));
  run_task({&job, 0, bound(1)});
  for (int64_t i = queued; i < chunks - 1; ++i) run_task(tasks[i]);  // not queued
  Task t;
  while (p.take(&job, &t)) run_task(t);  // ours, not yet taken by a worker
  std::unique_lock<std::mutex> lock(job.mu);
  job.done.wait(lock, [&] { return job.remaining == 0; });
  return !job.failed;
}

}  // namespace pool
}  // namespace jaxmpc

extern "C" JAXMPC_EXPORT int jaxmpc_native_set_threads(int n) {
  if (n < 0) return -1;
  jaxmpc::pool::requested.store(n, std::memory_order_relaxed);
  return jaxmpc::pool::current_threads();
}

extern "C" JAXMPC_EXPORT int jaxmpc_native_get_threads(void) { return jaxmpc::pool::current_threads(); }
