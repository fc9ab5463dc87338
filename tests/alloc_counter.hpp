#pragma once
// Heap allocation counter for tests: the test executable's malloc family
// interposes the C library's for every shared library (OpenBLAS, libgomp,
// libstdc++, ...), so allocations made anywhere in the process, by any
// thread, between start() and stop() are counted. Pass-through otherwise.
#include <cstdint>

namespace pp::test {
struct AllocCounter {
  static void start() noexcept;
  static uint64_t stop() noexcept;
};
}  // namespace pp::test
