#include "pp/util/checksum.hpp"

#include <xxhash.h>

namespace pp {

uint64_t hash64(const void* data, size_t size, uint64_t seed) noexcept {
  return XXH3_64bits_withSeed(data, size, seed);
}

}  // namespace pp
