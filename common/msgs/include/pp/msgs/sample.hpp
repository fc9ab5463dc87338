#pragma once
/// @file
/// Filling generated C structs from C++ without copies where possible.

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string_view>
#include <type_traits>

#include "patch_policy.h"

namespace pp::msgs {

/// Copies `src` into the bounded string `dst` (NUL-terminated). Returns false,
/// leaving `dst` empty, when `src` does not fit: ids are never truncated.
template <size_t N>
bool set_string(char (&dst)[N], std::string_view src) noexcept {
  if (src.size() >= N) {
    dst[0] = '\0';
    return false;
  }
  std::memcpy(dst, src.data(), src.size());
  dst[src.size()] = '\0';
  return true;
}

/// Points sequence `seq` at `n` elements the caller owns, without copying.
/// The memory must stay valid until the write that uses the sample returns;
/// Cyclone never frees it (_release = false).
template <class Seq, class E>
void borrow(Seq& seq, E* data, size_t n) noexcept {
  seq._buffer = const_cast<std::remove_const_t<E>*>(data);
  seq._length = static_cast<uint32_t>(n);
  seq._maximum = static_cast<uint32_t>(n);
  seq._release = false;
}

/// Fills a header. `stamp_ns` is what the content refers to; publish_ns is
/// set to now (wall clock).
void set_header(pp_msg_MessageHeader& h, std::string_view source_id, uint64_t seq, int64_t stamp_ns) noexcept;

/// What a chunk's producer sets; the payload is borrowed (see borrow()).
struct ChunkFields {
  std::string_view source_id, cell_id, policy_id;
  uint64_t seq = 0;
  uint32_t epoch = 1;
  int64_t t0_ns = 0;  ///< also the header stamp and source_capture_ns
  int64_t dt_ns = 0;
  uint32_t horizon = 0, action_dim = 0;
  pp_msg_ActionSpace space = pp_msg_ACTION_SPACE_JOINT_POSITION;
};
/// An ActionChunk from `f` whose payload is `n` values at `payload` (not
/// copied). For tools and tests that play a producer.
pp_msg_ActionChunk make_chunk(const ChunkFields& f, float* payload, size_t n) noexcept;

}  // namespace pp::msgs
