#include "pp/dds/endpoint.hpp"

#include "pp/dds/waitset.hpp"
#include "pp/util/time.hpp"

namespace pp::dds {

Entity::~Entity() {
  if (handle_ > 0) dds_delete(handle_);
}

Entity& Entity::operator=(Entity&& other) noexcept {
  if (this != &other) {
    if (handle_ > 0) dds_delete(handle_);
    handle_ = other.handle_;
    other.handle_ = 0;
  }
  return *this;
}

namespace {
std::string where(const std::string& topic, const QosSpec& qos) {
  return "topic '" + topic + "' (QoS " + (qos.name.empty() ? std::string("custom") : qos.name) + ": " +
         describe(qos) + ")";
}
}  // namespace

UntypedWriter::UntypedWriter(Participant& participant, const dds_topic_descriptor_t* descriptor,
                             const std::string& topic, const QosSpec& qos)
    : topic_(topic), qos_(qos) {
  dds_entity_t t = participant.topic(descriptor, topic);
  Qos q(qos);
  entity_ = Entity(check(dds_create_writer(participant.publisher(), t, q.get(), nullptr),
                         "creating writer on " + where(topic, qos)));
}

Status UntypedWriter::write_raw(const void* sample) noexcept {
  dds_return_t rc = dds_write(entity_.handle(), sample);
  if (rc == DDS_RETCODE_OK) {
    counters_.ok.fetch_add(1, std::memory_order_relaxed);
    return Status::kOk;
  }
  if (rc == DDS_RETCODE_TIMEOUT) {
    counters_.timeouts.fetch_add(1, std::memory_order_relaxed);
    return Status::kTimeout;
  }
  counters_.errors.fetch_add(1, std::memory_order_relaxed);
  return Status::kError;
}

uint32_t UntypedWriter::matched_readers() const {
  dds_publication_matched_status_t st{};
  if (dds_get_publication_matched_status(entity_.handle(), &st) < 0) return 0;
  return st.current_count;
}

bool UntypedWriter::wait_for_readers(uint32_t count, int64_t timeout_ns) const {
  const int64_t deadline = mono_ns() + timeout_ns;
  // A status condition on publication-matched wakes us on every change.
  // The writer's mask is restored afterwards, so handlers attached elsewhere
  // keep their statuses.
  uint32_t saved_mask = 0;
  dds_get_status_mask(entity_.handle(), &saved_mask);
  Entity ws(check(dds_create_waitset(DDS_CYCLONEDDS_HANDLE), "creating waitset for topic '" + topic_ + "'"));
  dds_set_status_mask(entity_.handle(), saved_mask | DDS_PUBLICATION_MATCHED_STATUS);
  check(dds_waitset_attach(ws.handle(), entity_.handle(), 0), "attaching writer of topic '" + topic_ + "'");
  bool ok = false;
  for (;;) {
    if (matched_readers() >= count) {
      ok = true;
      break;
    }
    int64_t left = deadline - mono_ns();
    if (left <= 0) break;
    if (dds_waitset_wait(ws.handle(), nullptr, 0, left) < 0) break;
  }
  dds_waitset_detach(ws.handle(), entity_.handle());
  dds_set_status_mask(entity_.handle(), saved_mask);
  return ok;
}

void UntypedWriter::assert_liveliness() noexcept { dds_assert_liveliness(entity_.handle()); }

bool UntypedReader::filter_trampoline(const void* sample, void* self) {
  auto* r = static_cast<UntypedReader*>(self);
  if (r->filter_(sample)) return true;
  r->counters_.filtered.fetch_add(1, std::memory_order_relaxed);
  return false;
}

UntypedReader::UntypedReader(Participant& participant, const dds_topic_descriptor_t* descriptor,
                             const std::string& topic, const QosSpec& qos, int batch, SampleFilter filter)
    : topic_(topic), qos_(qos), filter_(std::move(filter)), descriptor_(descriptor) {
  dds_entity_t t = 0;
  if (filter_) {
    private_topic_ = Entity(participant.private_topic(descriptor, topic));
    t = private_topic_.handle();
    dds_topic_filter f{};
    f.mode = DDS_TOPIC_FILTER_SAMPLE_ARG;
    f.f.sample_arg = &UntypedReader::filter_trampoline;
    f.arg = this;
    check(dds_set_topic_filter_extended(t, &f), "setting the content filter of topic '" + topic + "'");
  } else {
    t = participant.topic(descriptor, topic);
  }
  Qos q(qos);
  entity_ = Entity(check(dds_create_reader(participant.subscriber(), t, q.get(), nullptr),
                         "creating reader on " + where(topic, qos)));
  const size_t n = static_cast<size_t>(batch > 0 ? batch : 1);
  infos_.resize(n);
  for (size_t i = 0; i < n; ++i) samples_.push_back(dds_alloc(descriptor->m_size));  // zeroed
}

UntypedReader::~UntypedReader() {
  entity_ = Entity();  // delete the reader before the samples it fills
  for (void* s : samples_) dds_sample_free(s, descriptor_, DDS_FREE_ALL);
}

ReaderEvents UntypedReader::events() const {
  ReaderEvents ev;
  dds_requested_deadline_missed_status_t dl{};
  if (dds_get_requested_deadline_missed_status(entity_.handle(), &dl) == 0) ev.deadline_missed_total = dl.total_count;
  dds_liveliness_changed_status_t lv{};
  if (dds_get_liveliness_changed_status(entity_.handle(), &lv) == 0) {
    ev.alive_writers = lv.alive_count;
    ev.not_alive_writers = lv.not_alive_count;
    ev.alive_change = lv.alive_count_change;
    ev.not_alive_change = lv.not_alive_count_change;
    ev.liveliness_last_writer = lv.last_publication_handle;
  }
  dds_subscription_matched_status_t m{};
  if (dds_get_subscription_matched_status(entity_.handle(), &m) == 0) ev.matched_writers = m.current_count;
  return ev;
}

std::pair<uint64_t, uint64_t> UntypedReader::samples_lost_rejected() const {
  dds_sample_lost_status_t lost{};
  dds_sample_rejected_status_t rej{};
  const bool ok1 = dds_get_sample_lost_status(entity_.handle(), &lost) == 0;
  const bool ok2 = dds_get_sample_rejected_status(entity_.handle(), &rej) == 0;
  return {ok1 ? lost.total_count : 0, ok2 ? rej.total_count : 0};
}

int UntypedReader::take() noexcept {
  int n = dds_take(entity_.handle(), samples_.data(), infos_.data(), samples_.size(),
                   static_cast<uint32_t>(samples_.size()));
  if (n < 0) counters_.errors.fetch_add(1, std::memory_order_relaxed);
  return n;
}

}  // namespace pp::dds
