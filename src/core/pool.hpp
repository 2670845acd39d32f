// A small persistent thread pool for the sample loop of one node (smoothing.cpp): run(task) calls task(w) for
// w = 0 .. size()-1, w = 0 on the calling thread, and returns when every call has returned. A node's work is
// tens of microseconds, so the workers busy-wait up to kSpin for the next task before they block (a
// sched_yield between the checks measured slower on the cube-lift rollout: 1.4x on 2 threads instead of 1.6x).
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace rs_ocp {

class ThreadPool {
 public:
  explicit ThreadPool(int threads) {
    for (int w = 1; w < threads; ++w) workers_.emplace_back([this, w] { loop(w); });
  }
  ~ThreadPool() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
      generation_.fetch_add(1);
    }
    wake_.notify_all();
    for (auto& t : workers_) t.join();
  }
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return static_cast<int>(workers_.size()) + 1; }

  void run(const std::function<void(int)>& task) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      task_ = &task;
      pending_.store(static_cast<int>(workers_.size()));
      generation_.fetch_add(1);
    }
    wake_.notify_all();
    task(0);
    spin_while([this] { return pending_.load() != 0; });
    if (pending_.load() != 0) {
      std::unique_lock<std::mutex> lock(mutex_);
      done_.wait(lock, [this] { return pending_.load() == 0; });
    }
  }

 private:
  // busy-wait while busy() for at most kSpin (a node's work is shorter: no system call on the way), then yield
  template <class Busy>
  static void spin_while(Busy busy) {
    const auto until = std::chrono::steady_clock::now() + kSpin;
    while (busy()) {
      for (int i = 0; i < 64 && busy(); ++i) {
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
      }
      if (std::chrono::steady_clock::now() > until) return;
    }
  }
  static constexpr std::chrono::microseconds kSpin{200};

  void loop(int w) {
    long seen = 0;
    for (;;) {
      spin_while([&] { return generation_.load() == seen; });
      if (generation_.load() == seen) {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return generation_.load() != seen; });
      }
      const std::function<void(int)>* task;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (stop_) return;
        seen = generation_.load();
        task = task_;
      }
      (*task)(w);
      if (pending_.fetch_sub(1) == 1) {
        std::lock_guard<std::mutex> lock(mutex_);
        done_.notify_one();
      }
    }
  }

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(int)>* task_ = nullptr;
  std::atomic<long> generation_{0};
  std::atomic<int> pending_{0};
  bool stop_ = false;
};

}  // namespace rs_ocp
