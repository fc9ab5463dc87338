#pragma once
// SIGINT/SIGTERM handling for the tools: the signal thread sets a flag and
// wakes the WaitSet through a guard condition, under a mutex so it never
// touches a guard that is being destroyed.

#include <atomic>
#include <mutex>

#include "pp/dds/waitset.hpp"

namespace pp::tools {

class Shutdown {
 public:
  /// Called from the signal thread (pp::ShutdownSignal).
  void request() {
    stop_ = true;
    std::lock_guard<std::mutex> lock(mutex_);
    if (guard_ != nullptr) guard_->trigger();
  }
  bool requested() const noexcept { return stop_.load(); }
  void set() noexcept { stop_ = true; }

  /// Registers `guard` for the lifetime of this object (declare it right
  /// after the guard, so it is unregistered first).
  class Attach {
   public:
    Attach(Shutdown& s, pp::dds::GuardCondition& g) : s_(s) {
      std::lock_guard<std::mutex> lock(s_.mutex_);
      s_.guard_ = &g;
      if (s_.stop_) g.trigger();
    }
    ~Attach() {
      std::lock_guard<std::mutex> lock(s_.mutex_);
      s_.guard_ = nullptr;
    }
    Attach(const Attach&) = delete;
    Attach& operator=(const Attach&) = delete;

   private:
    Shutdown& s_;
  };

 private:
  std::atomic<bool> stop_{false};
  std::mutex mutex_;
  pp::dds::GuardCondition* guard_ = nullptr;
};

}  // namespace pp::tools
