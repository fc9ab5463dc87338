// See alloc_counter.hpp. Counts heap allocations made by any thread while
// counting is switched on: the executable's malloc family interposes the C
// library's for every shared library (OpenBLAS, libgomp, libstdc++, ...),
// so allocations inside them are seen too. Pass-through otherwise.
//
// Under AddressSanitizer or ThreadSanitizer the sanitizer owns malloc (an
// interposer of our own runs during its initialisation and crashes, or frees
// its pointers with the C library), so there the counter uses the
// sanitizer's allocation hooks instead, which see the same allocations.

#include "alloc_counter.hpp"

#include <atomic>
#include <cerrno>
#include <cstddef>

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define PP_ALLOC_COUNTER_HOOKS 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer)
#define PP_ALLOC_COUNTER_HOOKS 1
#endif
#endif

#ifdef PP_ALLOC_COUNTER_HOOKS
// From the sanitizer runtime (sanitizer/allocator_interface.h, which GCC does
// not install): called on every allocation and free.
extern "C" int __sanitizer_install_malloc_and_free_hooks(void (*malloc_hook)(const volatile void*, size_t),
                                                          void (*free_hook)(const volatile void*));
#endif

#ifndef PP_ALLOC_COUNTER_HOOKS
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);
}
#endif

namespace {
std::atomic<bool> g_on{false};
std::atomic<uint64_t> g_count{0};
inline void note() {
  if (g_on.load(std::memory_order_relaxed)) g_count.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

#ifdef PP_ALLOC_COUNTER_HOOKS
namespace {
void on_malloc(const volatile void*, size_t) { note(); }
void on_free(const volatile void*) {}
// Installed before main: counting is off until start().
const int g_hooks_installed = __sanitizer_install_malloc_and_free_hooks(on_malloc, on_free);
}  // namespace
#else
extern "C" {
void* malloc(size_t n) {
  note();
  return __libc_malloc(n);
}
void* calloc(size_t a, size_t b) {
  note();
  return __libc_calloc(a, b);
}
void* realloc(void* p, size_t n) {
  note();
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
void* memalign(size_t align, size_t n) {
  note();
  return __libc_memalign(align, n);
}
void* aligned_alloc(size_t align, size_t n) {
  note();
  return __libc_memalign(align, n);
}
int posix_memalign(void** out, size_t align, size_t n) {
  note();
  void* p = __libc_memalign(align, n);
  if (p == nullptr) return ENOMEM;
  *out = p;
  return 0;
}
}
#endif

namespace pp::test {
void AllocCounter::start() noexcept {
  g_count = 0;
  g_on = true;
}
uint64_t AllocCounter::stop() noexcept {
  g_on = false;
  return g_count.load();
}
}  // namespace pp::test
