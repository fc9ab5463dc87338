// What a service does with a sample from the network, on arbitrary bytes:
// the first byte picks the topic (registry order), the rest is its CDR
// payload. Cyclone's own checks (normalize) run first, as on reception;
// a sample they accept is deserialised and given to the topic's
// well-formedness check, its one-line summary and key; an ActionChunk that
// passes its check goes through the bridge's ChunkGate.
#include <dds/ddsi/ddsi_cdrstream.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "fuzz_support.hpp"
#include "pp/franka_bridge/chunk_gate.hpp"
#include "pp/msgs/registry.hpp"
#include "pp/msgs/types.hpp"

namespace {

// PP_FUZZ_VERBOSE=1: one line per input (what it reached), for checking seeds.
const bool kVerbose = [] {
  const char* v = std::getenv("PP_FUZZ_VERBOSE");
  return v != nullptr && *v == '1';
}();

void gate(const pp_msg_ActionChunk& c) {
  pp::franka_bridge::GateConfig gc;
  pp::franka_bridge::ChunkGate gate(gc);
  pp::franka_bridge::Snapshot now;
  now.q = now.q_cmd = {0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785};
  now.gripper_width_m = now.gripper_cmd_m = 0.04;
  // "Now" is the bridge's own clock, never a received value: 1 ms after the
  // capture when that is a plausible clock reading (the fresh case the seeds
  // start from), else a fixed one; then once more at the end of the clock's
  // range (every bound must saturate, not overflow).
  constexpr int64_t kClock = 1'800'000'000'000'000'000;  // 2027 in CLOCK_REALTIME ns
  const bool plausible = c.source_capture_ns > 0 && c.source_capture_ns < 4 * kClock;
  now.t_ns = plausible ? c.source_capture_ns + 1'000'000 : kClock;
  pp::franka_bridge::Plan plan;
  std::string why;
  const auto r1 = gate.admit(c, now, now.t_ns, plan, why);
  if (kVerbose) std::printf("  gate, fresh: %s %s\n", pp::franka_bridge::to_string(r1), why.c_str());
  pp::franka_bridge::ChunkGate fresh(gc);  // a second gate: the first one has seen this seq
  now.t_ns = INT64_MAX - 1;
  const auto r2 = fresh.admit(c, now, now.t_ns, plan, why);
  if (kVerbose) std::printf("  gate at the clock's end: %s %s\n", pp::franka_bridge::to_string(r2), why.c_str());
}

}  // namespace

PP_FUZZ_TARGET {
  if (size < 1 || size - 1 > UINT32_MAX) return 0;
  const auto& topics = pp::msgs::topics();
  const pp::msgs::TopicInfo& topic = topics[data[0] % topics.size()];
  const dds_topic_descriptor_t* d = topic.descriptor;
  std::vector<char> cdr(data + 1, data + size);  // normalize works in place
  const uint32_t xcdr = dds_stream_minimum_xcdr_version(d->m_ops);
  uint32_t off = 0;
  if (cdr.empty() ||
      dds_stream_normalize_data(cdr.data(), &off, static_cast<uint32_t>(cdr.size()), false, xcdr, d->m_ops) == nullptr)
  {
    if (kVerbose) std::printf("%s: refused by CDR normalize\n", topic.type_name);
    return 0;
  }
  void* sample = std::calloc(1, d->m_size);
  dds_istream_t is;
  dds_istream_init(&is, off, cdr.data(), xcdr);
  dds_stream_read(&is, static_cast<char*>(sample), d->m_ops);
  const char* problem = topic.check(sample);
  const bool ok = problem == nullptr;
  if (kVerbose) std::printf("%s: %s\n", topic.type_name, ok ? "well-formed" : problem);
  (void)topic.size_bytes(sample);
  (void)topic.summary(sample);
  (void)topic.key(sample);
  if (ok && std::strcmp(topic.type_name, "pp::msg::ActionChunk") == 0) gate(*static_cast<const pp_msg_ActionChunk*>(sample));
  dds_istream_fini(&is);
  dds_stream_free_sample(sample, d->m_ops);
  std::free(sample);
  return 0;
}
