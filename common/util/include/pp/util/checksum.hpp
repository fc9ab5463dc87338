#pragma once
/// @file
/// 64-bit content hash (XXH3) used for payload checksums and model fingerprints.

#include <cstddef>
#include <cstdint>

namespace pp {

/// XXH3-64 of `size` bytes at `data` with `seed`. Thread-safe, no allocation.
uint64_t hash64(const void* data, size_t size, uint64_t seed = 0) noexcept;

}  // namespace pp
