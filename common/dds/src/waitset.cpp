#include "pp/dds/waitset.hpp"

namespace pp::dds {

GuardCondition::GuardCondition(Participant& participant)
    : entity_(check(dds_create_guardcondition(participant.handle()), "creating guard condition")) {}

void GuardCondition::trigger() noexcept { dds_set_guardcondition(entity_.handle(), true); }
void GuardCondition::reset() noexcept { dds_set_guardcondition(entity_.handle(), false); }
bool GuardCondition::triggered() const noexcept {
  bool t = false;
  dds_read_guardcondition(entity_.handle(), &t);
  return t;
}

WaitSet::WaitSet(Participant& participant)
    : waitset_(check(dds_create_waitset(participant.handle()), "creating waitset")) {}

WaitSet::~WaitSet() {
  for (const auto& a : attachments_) dds_waitset_detach(waitset_.handle(), a->entity);
  for (dds_entity_t c : owned_conditions_) dds_delete(c);
}

void WaitSet::on_data(const UntypedReader& reader, std::function<void()> handler) {
  dds_entity_t cond = check(dds_create_readcondition(reader.handle(), DDS_ANY_STATE),
                            "creating read condition on topic '" + reader.topic() + "'");
  owned_conditions_.push_back(cond);
  auto a = std::make_unique<Attachment>(
      Attachment{Attachment::Kind::kData, cond, reader.handle(), 0, std::move(handler), nullptr});
  check(dds_waitset_attach(waitset_.handle(), cond, reinterpret_cast<dds_attach_t>(a.get())),
        "attaching read condition of topic '" + reader.topic() + "'");
  attachments_.push_back(std::move(a));
}

void WaitSet::on_status(dds_entity_t entity, uint32_t mask, std::function<void(uint32_t)> handler) {
  check(dds_set_status_mask(entity, mask), "setting status mask");
  auto a = std::make_unique<Attachment>(
      Attachment{Attachment::Kind::kStatus, entity, entity, mask, nullptr, std::move(handler)});
  check(dds_waitset_attach(waitset_.handle(), entity, reinterpret_cast<dds_attach_t>(a.get())),
        "attaching status condition");
  attachments_.push_back(std::move(a));
}

void WaitSet::on_guard(const GuardCondition& guard, std::function<void()> handler) {
  auto a = std::make_unique<Attachment>(
      Attachment{Attachment::Kind::kGuard, guard.handle(), guard.handle(), 0, std::move(handler), nullptr});
  check(dds_waitset_attach(waitset_.handle(), guard.handle(), reinterpret_cast<dds_attach_t>(a.get())),
        "attaching guard condition");
  attachments_.push_back(std::move(a));
}

int WaitSet::dispatch(int64_t timeout_ns) {
  triggered_.resize(attachments_.size() + 1);
  dds_duration_t timeout = timeout_ns < 0 ? DDS_INFINITY : timeout_ns;
  dds_return_t n = dds_waitset_wait(waitset_.handle(), triggered_.data(), triggered_.size(), timeout);
  if (n <= 0) return 0;
  int ran = 0;
  for (dds_return_t i = 0; i < n && static_cast<size_t>(i) < triggered_.size(); ++i) {
    auto* a = reinterpret_cast<Attachment*>(triggered_[static_cast<size_t>(i)]);
    switch (a->kind) {
      case Attachment::Kind::kData:
      case Attachment::Kind::kGuard:
        a->on_event();
        break;
      case Attachment::Kind::kStatus: {
        uint32_t changed = 0;
        dds_take_status(a->owner, &changed, a->mask);
        if (changed != 0) a->on_status(changed);
        break;
      }
    }
    ++ran;
  }
  return ran;
}

}  // namespace pp::dds
