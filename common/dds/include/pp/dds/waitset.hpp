#pragma once
/// @file
/// Event-driven receive: a WaitSet that dispatches to handlers when a reader
/// has data, when an entity's status changes (deadline missed, liveliness
/// changed, matched) or when a guard condition is triggered (shutdown). No
/// sleep polling anywhere.
///
/// Thread-safety: attach*() and dispatch() from one thread; GuardCondition::
/// trigger() from any thread (including signal-handling threads).

#include <dds/dds.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"

namespace pp::dds {

class GuardCondition {
 public:
  explicit GuardCondition(Participant& participant);
  void trigger() noexcept;
  void reset() noexcept;
  bool triggered() const noexcept;
  dds_entity_t handle() const noexcept { return entity_.handle(); }

 private:
  Entity entity_;
};

class WaitSet {
 public:
  explicit WaitSet(Participant& participant);
  ~WaitSet();
  WaitSet(const WaitSet&) = delete;
  WaitSet& operator=(const WaitSet&) = delete;

  /// `handler` runs when `reader` has unread samples; it should take them
  /// (e.g. Reader<T>::take_each), or it runs again on the next dispatch.
  void on_data(const UntypedReader& reader, std::function<void()> handler);
  /// `handler(changed)` runs when a status in `mask` (DDS_*_STATUS bits) of
  /// `entity` changes; `changed` holds the bits, which are reset. One status
  /// handler per entity.
  void on_status(dds_entity_t entity, uint32_t mask, std::function<void(uint32_t changed)> handler);
  /// `handler` runs while `guard` is triggered (reset it in the handler, or
  /// stop dispatching).
  void on_guard(const GuardCondition& guard, std::function<void()> handler);

  /// Waits up to `timeout_ns` (negative: forever) and runs the handlers of
  /// everything that triggered. Returns how many ran (0: timeout).
  int dispatch(int64_t timeout_ns);

 private:
  struct Attachment {
    enum class Kind { kData, kStatus, kGuard } kind;
    dds_entity_t entity;     // the entity attached (condition or reader)
    dds_entity_t owner;      // entity whose status is taken (status kind)
    uint32_t mask;
    std::function<void()> on_event;
    std::function<void(uint32_t)> on_status;
  };
  Entity waitset_;
  std::vector<dds_entity_t> owned_conditions_;
  std::vector<std::unique_ptr<Attachment>> attachments_;
  std::vector<dds_attach_t> triggered_;
};

}  // namespace pp::dds
