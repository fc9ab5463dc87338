#pragma once
// Allocations: every live backend allocation that may hold weights, with a
// generation number, so that a backend's cache of converted weights (the
// CUDA fp16/bf16 copies, the CPU's packed bf16 weights) can tell a weight
// from a new allocation that reuses its address (the allocators hand freed
// addresses out again: a hot-swapped encoder's weights may land where the
// old one's were), and learns which buffers were freed, to drop their
// copies. One registry per process for host and device memory (their
// addresses do not overlap). Internal to pp::engine.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <map>
#include <mutex>
#include <vector>

namespace pp::engine::detail {

class Allocations {
 public:
  // A weight cache's inbox: generations of the buffers freed since it last looked.
  struct Listener {
    std::vector<uint64_t> freed;
  };
  static Allocations& get() {
    static Allocations a;
    return a;
  }
  void add(const void* p, size_t bytes) {
    std::lock_guard<std::mutex> lock(mu_);
    live_[reinterpret_cast<uintptr_t>(p)] = {bytes, next_++};
  }
  void remove(const void* p) {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = live_.find(reinterpret_cast<uintptr_t>(p));
    if (it == live_.end()) return;
    for (Listener* l : listeners_) l->freed.push_back(it->second.generation);
    live_.erase(it);
  }
  void subscribe(Listener* l) {
    std::lock_guard<std::mutex> lock(mu_);
    listeners_.push_back(l);
  }
  void unsubscribe(Listener* l) noexcept {
    std::lock_guard<std::mutex> lock(mu_);
    listeners_.erase(std::remove(listeners_.begin(), listeners_.end(), l), listeners_.end());
  }
  // Swaps the generations freed since the last call into `out` (cleared
  // first); no allocation when nothing was freed.
  void take_freed(Listener* l, std::vector<uint64_t>& out) {
    out.clear();
    std::lock_guard<std::mutex> lock(mu_);
    if (!l->freed.empty()) out.swap(l->freed);
  }
  // Generation of the live allocation holding p, 0 when none does (memory
  // allocated otherwise). No allocation.
  uint64_t generation(const void* p) {
    const uintptr_t a = reinterpret_cast<uintptr_t>(p);
    std::lock_guard<std::mutex> lock(mu_);
    auto it = live_.upper_bound(a);
    if (it == live_.begin()) return 0;
    --it;
    return a < it->first + it->second.bytes ? it->second.generation : 0;
  }

 private:
  struct Entry {
    size_t bytes;
    uint64_t generation;
  };
  std::mutex mu_;
  std::map<uintptr_t, Entry> live_;
  std::vector<Listener*> listeners_;
  uint64_t next_ = 1;
};

}  // namespace pp::engine::detail
