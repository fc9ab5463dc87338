#include "pp/policy_trunk/service.hpp"

#include <atomic>
#include <cinttypes>
#include <cmath>
#include <cstring>

#include "pp/dds/waitset.hpp"
#include "pp/engine/backend.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/chunk_contract.hpp"
#include "pp/models/policy.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/tensor.hpp"
#include "pp/msgs/types.hpp"
#include "pp/policy_trunk/admission.hpp"
#include "pp/policy_trunk/window.hpp"
#include "pp/service/service.hpp"
#include "pp/util/error.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace pp::policy_trunk {

namespace {

std::string hex(uint64_t v) {
  char b[24];
  std::snprintf(b, sizeof b, "%016" PRIx64, v);
  return b;
}

pp_msg_ActionSpace wire_space(models::ActionSpaceKind k) {
  switch (k) {
    case models::ActionSpaceKind::kEeDeltaPose: return pp_msg_ACTION_SPACE_EE_DELTA_POSE;
    case models::ActionSpaceKind::kEeAbsolutePose: return pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
    case models::ActionSpaceKind::kJointPosition: return pp_msg_ACTION_SPACE_JOINT_POSITION;
    case models::ActionSpaceKind::kJointVelocity: return pp_msg_ACTION_SPACE_JOINT_VELOCITY;
  }
  return pp_msg_ACTION_SPACE_EE_DELTA_POSE;
}

// One registered checkpoint, loaded, with its window.
struct Slot {
  config::PolicyRegistration reg;
  std::unique_ptr<models::Policy> policy;
  uint64_t expected_fingerprint = 0;  // 0: any fingerprint of the encoder id
  std::unique_ptr<FrameWindow> window;
  std::vector<float> goal;  // image goal [P, D] or vector goal [goal_dim]
  bool have_goal = false;
  uint64_t goal_id = 0;
};

}  // namespace

struct PolicyService::Impl {
  config::PolicyTrunkConfig cfg;
  std::unique_ptr<engine::Backend> backend;
  std::vector<Slot> slots;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Reader<pp_msg_PatchFeatures>> features_reader;
  std::unique_ptr<dds::Reader<pp_msg_RobotState>> state_reader;
  std::unique_ptr<dds::Reader<pp_msg_Goal>> goal_reader;
  std::unique_ptr<dds::Reader<pp_msg_SimClock>> clock_reader;
  std::unique_ptr<dds::Reader<pp_msg_EpisodeEvent>> episode_reader;
  int64_t sim_now_ns = 0;  // use_sim_time: the newest SimClock
  uint64_t sim_episode = 0;
  std::unique_ptr<dds::Writer<pp_msg_ActionChunk>> chunk_writer;
  std::unique_ptr<dds::Writer<pp_msg_ServiceStatus>> status_writer;
  std::unique_ptr<dds::GuardCondition> stop_guard;
  std::atomic<bool> stop{false};
  service::StatusReport report;
  std::string goal_cell;

  FeatureAdmission admission;  // which features reach which window; the active slot and its producer
  uint32_t epoch = 0;      // bumped on every reset and policy switch
  uint64_t chunk_seq = 0;  // header.seq of ActionChunk
  bool pending = false;    // a frame was appended since the last inference
  uint64_t accepted_since_infer = 0;
  // newest frame's identity, for the chunk
  uint64_t src_seq = 0, src_fp = 0;
  int64_t src_capture_ns = 0;

  pp_msg_RobotState state{};
  bool have_state = false;
  int64_t state_rx_ns = 0;
  std::vector<float> chunk_payload;

  // statistics
  LatencyWindow lat_infer{1024}, lat_capture_to_chunk{1024};
  RateMeter rate_in, rate_out;
  uint64_t published = 0, write_failures = 0, refused_encoder = 0, refused_shape = 0, stale = 0, duplicates = 0,
           out_of_order = 0, gaps = 0, episodes = 0, switches = 0, waiting_goal = 0, waiting_state = 0,
           infer_errors = 0, bad_outputs = 0, other_cells = 0, future = 0, other_producers = 0;
  std::string last_problem;  // the newest problem of this status window
  std::string refusal;       // why features are being refused now (cleared by accepted features)

  explicit Impl(const config::PolicyTrunkConfig& c)
      : cfg(c),
        report(c.identity().service_id(), "policy_trunk", c.identity().cell_id()),
        admission({kNsPerS, static_cast<int64_t>(c.max_feature_age_ms() * 1e6), static_cast<int64_t>(c.episode_gap_ms() * 1e6)}) {}

  void problem(std::string p) {
    static log::RateLimiter limit(5 * kNsPerS);
    if (limit.admit(mono_ns())) spdlog::warn("{}", p);
    last_problem = std::move(p);
  }

  // ---- features ----
  int match(const pp_msg_PatchFeatures& s) const {
    for (size_t i = 0; i < slots.size(); ++i) {
      const Slot& sl = slots[i];
      if (sl.reg.encoder_id() == s.encoder_id &&
          (sl.expected_fingerprint == 0 || sl.expected_fingerprint == s.encoder_fingerprint)) {
        return static_cast<int>(i);
      }
    }
    return -1;
  }

  // Why `s` does not fit the slot's observation spec, or empty.
  static std::string shape_mismatch(const Slot& sl, const pp_msg_PatchFeatures& s) {
    const auto& o = sl.policy->config().obs;
    auto want = [](const char* what, int64_t expected, int64_t got) {
      return std::string(what) + ": expected " + std::to_string(expected) + ", got " + std::to_string(got);
    };
    if (s.num_views != o.views) return want("num_views", o.views, s.num_views);
    if (s.token_dim != o.token_dim) return want("token_dim", o.token_dim, s.token_dim);
    if (o.tokens == models::ObsTokens::kPatches) {
      if (s.grid_h != o.grid_h) return want("grid_h", o.grid_h, s.grid_h);
      if (s.grid_w != o.grid_w) return want("grid_w", o.grid_w, s.grid_w);
    } else if ((o.tokens == models::ObsTokens::kCls ? s.cls._length : s.pooled._length) == 0) {
      return std::string("the checkpoint reads the ") + models::to_string(o.tokens) +
             " token, which these features do not carry";
    }
    return {};
  }

  // Decodes the tokens the checkpoint reads into dst [P, D].
  static void decode(const Slot& sl, const pp_msg_PatchFeatures& s, float* dst) {
    const auto& o = sl.policy->config().obs;
    const dds_sequence_octet& src = o.tokens == models::ObsTokens::kPatches ? s.payload
                                    : o.tokens == models::ObsTokens::kCls   ? s.cls
                                                                            : s.pooled;
    msgs::decode_tensor(src._buffer, static_cast<size_t>(o.tokens_per_frame() * o.token_dim), s.dtype, dst);
  }

  void reset_episode(const char* why) {
    ++epoch;
    ++episodes;
    pending = false;
    spdlog::info("new episode ({}): epoch {}", why, epoch);
  }

  // "now": the wall clock, or a simulated cell's (use_sim_time; the wall
  // clock until its first SimClock).
  int64_t clock_now() const { return cfg.use_sim_time() && sim_now_ns != 0 ? sim_now_ns : wall_ns(); }

  void on_episode(const pp_msg_EpisodeEvent& e) {
    if (cfg.identity().cell_id() != e.cell_id || e.kind != pp_msg_EPISODE_EVENT_START || e.episode_id == sim_episode) return;
    sim_episode = e.episode_id;
    for (auto& sl : slots) sl.window->reset();
    reset_episode("episode start");
  }

  // The admission rules are FeatureAdmission's (pp/policy_trunk/admission.hpp);
  // here: the facts it needs, and what each verdict does (counters, the
  // status message, window and episode resets, the window itself).
  void on_features(const pp_msg_PatchFeatures& s) {
    const int64_t now = clock_now();
    rate_in.tick(mono_ns(), s.payload._length);
    int64_t oldest = s.capture_ns._buffer[0];
    for (uint32_t v = 1; v < s.capture_ns._length; ++v) oldest = std::min(oldest, s.capture_ns._buffer[v]);
    FeatureFacts f;
    f.goal_cell = goal_cell == s.cell_id;
    f.this_cell = cfg.identity().cell_id() == s.cell_id;
    f.oldest_capture_ns = oldest;
    f.now_ns = now;
    f.slot = match(s);
    f.source_id = s.header.source_id;
    std::string why;
    if (f.slot >= 0) {
      const Slot& sl = slots[static_cast<size_t>(f.slot)];
      why = shape_mismatch(sl, s);
      f.shape_fits = why.empty();
      f.needs_proprio = sl.policy->config().obs.proprio_dim > 0;
      f.state_fresh = have_state && mono_ns() - state_rx_ns <= static_cast<int64_t>(cfg.max_state_age_ms() * 1e6);
    }
    const int before = admission.active();
    const auto r = admission.decide(f);
    switch (r.verdict) {
      case Admission::kOtherCell: ++other_cells; return;
      case Admission::kFuture:
        ++future;
        problem("features from " + std::string(s.header.source_id) + ": capture stamp " +
                std::to_string((oldest - now) / 1000000) + " ms in the future (clocks not synchronised?)");
        return;
      case Admission::kUnknownEncoder: refuse_encoder(s, r.deactivated); return;
      case Admission::kShape:
        ++refused_shape;
        refusal = "refusing features of encoder " + std::string(s.encoder_id) + " for policy " +
                  slots[static_cast<size_t>(f.slot)].policy->config().policy_id + ": " + why;
        problem(refusal);
        return;
      case Admission::kGoal: take_image_goal(slots[static_cast<size_t>(f.slot)], f.slot, s); return;
      case Admission::kOtherProducer:
        ++other_producers;
        problem("features from '" + std::string(s.header.source_id) + "' dropped: cell " + cfg.identity().cell_id() +
                " is served from '" + admission.active_source() + "'");
        return;
      case Admission::kStale: {
        ++stale;
        const int64_t age = now - std::max(oldest, now - int64_t{1'000'000'000'000'000});
        problem("features " + std::to_string(s.frame_seq) + " are " + std::to_string(age / 1000000) +
                " ms old (max_feature_age_ms " + std::to_string(static_cast<int64_t>(cfg.max_feature_age_ms())) + ")");
        return;
      }
      case Admission::kWaitingState:
      case Admission::kAdmit: break;
    }
    Slot& sl = slots[static_cast<size_t>(f.slot)];
    if (r.switched) {
      if (before >= 0 || switches == 0) {
        spdlog::info("encoder {} ({}) -> policy {} from {}", s.encoder_id, hex(s.encoder_fingerprint),
                     sl.policy->config().policy_id, sl.reg.checkpoint_dir());
      }
      ++switches;
      sl.window->reset();
      reset_episode("policy switch");
    }
    if (r.verdict == Admission::kWaitingState) {
      ++waiting_state;
      problem("policy " + sl.policy->config().policy_id + " needs proprioception: no RobotState of cell " +
              cfg.identity().cell_id() + " newer than max_state_age_ms");
      return;
    }
    append(sl, s, oldest, now, r.switched);
  }

  void refuse_encoder(const pp_msg_PatchFeatures& s, bool deactivated) {
    ++refused_encoder;
    std::string known;
    for (const auto& sl : slots) {
      known += (known.empty() ? "" : ", ") + sl.reg.encoder_id() +
               (sl.expected_fingerprint ? "/" + hex(sl.expected_fingerprint) : std::string("/any"));
    }
    refusal = "refusing features of encoder " + std::string(s.encoder_id) + " (fingerprint " +
              hex(s.encoder_fingerprint) + "): no registered policy (registered: " + known + ")";
    problem(refusal);
    // The stream being served switched to an unregistered encoder (a hot
    // swap upstream): the old policy must not act on it.
    if (deactivated) reset_episode("unregistered encoder");
  }

  void take_image_goal(Slot& sl, int idx, const pp_msg_PatchFeatures& s) {
    if (sl.policy->config().obs.goal != models::GoalKind::kImage) return;
    decode(sl, s, sl.goal.data());
    if (!sl.have_goal || sl.goal_id != s.frame_seq) {
      sl.have_goal = true;
      sl.goal_id = s.frame_seq;
      if (idx == admission.active()) {
        sl.window->reset();
        reset_episode("new image goal");
      }
    }
  }

  // The admitted frame into the slot's window (features, then proprioception).
  void append(Slot& sl, const pp_msg_PatchFeatures& s, int64_t oldest, int64_t now, bool switched) {
    const auto& o = sl.policy->config().obs;
    const FrameVerdict v = sl.window->push(std::string(s.header.source_id), s.frame_seq, oldest,
                                           static_cast<int64_t>(cfg.episode_gap_ms() * 1e6));
    switch (v) {
      case FrameVerdict::kDuplicate: ++duplicates; return;
      case FrameVerdict::kOutOfOrder:
        ++out_of_order;
        problem("features " + std::to_string(s.frame_seq) + " arrived after " +
                std::to_string(sl.window->newest_seq()) + ": dropped");
        return;
      case FrameVerdict::kGap: gaps += sl.window->missed(); break;
      case FrameVerdict::kNewEpisode:
        if (!switched) reset_episode("window start");
        break;
      case FrameVerdict::kAppended: break;
    }
    decode(sl, s, sl.window->slot());
    if (o.proprio_dim > 0) {
      float* p = sl.window->proprio_slot();
      for (int j = 0; j < 7; ++j) p[j] = static_cast<float>(state.q_rad[j]);
      if (o.proprio_dim == 8) p[7] = static_cast<float>(state.gripper_width_m);
    }
    admission.accepted(s.header.source_id, now, v == FrameVerdict::kNewEpisode);
    refusal.clear();
    src_seq = s.frame_seq;
    src_fp = s.encoder_fingerprint;
    src_capture_ns = oldest;
    pending = true;
    ++accepted_since_infer;
  }

  void on_goal(const pp_msg_Goal& g) {
    if (cfg.identity().cell_id() != g.cell_id) return;
    for (size_t i = 0; i < slots.size(); ++i) {
      Slot& sl = slots[i];
      const auto& o = sl.policy->config().obs;
      if (o.goal != models::GoalKind::kVector || g.kind != pp_msg_GOAL_KIND_VECTOR) continue;
      if (static_cast<int64_t>(g.vector._length) != o.goal_dim) {
        problem("goal " + std::to_string(g.goal_id) + ": vector of " + std::to_string(g.vector._length) +
                " values, policy " + sl.policy->config().policy_id + " expects goal_dim " + std::to_string(o.goal_dim));
        continue;
      }
      std::memcpy(sl.goal.data(), g.vector._buffer, g.vector._length * sizeof(float));
      if (!sl.have_goal || sl.goal_id != g.goal_id) {
        sl.have_goal = true;
        sl.goal_id = g.goal_id;
        if (static_cast<int>(i) == admission.active()) {
          sl.window->reset();
          reset_episode("new goal");
        }
      }
    }
  }

  void infer() {
    if (!pending || admission.active() < 0) return;
    if (accepted_since_infer < cfg.infer_every()) return;
    Slot& sl = slots[static_cast<size_t>(admission.active())];
    const auto& c = sl.policy->config();
    if (c.obs.goal != models::GoalKind::kNone && !sl.have_goal) {
      ++waiting_goal;
      problem("policy " + c.policy_id + " is goal-conditioned (" + models::to_string(c.obs.goal) +
              " goal); no goal received for cell " + cfg.identity().cell_id());
      return;
    }
    pending = false;
    accepted_since_infer = 0;
    models::PolicyInput in;
    in.features = sl.window->features();
    in.frames = sl.window->count();
    in.proprio = c.obs.proprio_dim > 0 ? sl.window->proprio() : nullptr;
    in.goal = c.obs.goal != models::GoalKind::kNone ? sl.goal.data() : nullptr;
    models::SampleOptions opt;
    opt.argmax = cfg.argmax();
    opt.temperature = cfg.temperature();
    opt.steps = cfg.diffusion_steps();
    const int64_t t0 = mono_ns();
    const int64_t start_wall = wall_ns();
    models::PolicyOutput out;
    try {
      out = sl.policy->run(in, opt);
    } catch (const Error& e) {
      ++infer_errors;
      problem(std::string("inference failed: ") + e.what());
      return;
    }
    const int64_t end_wall = wall_ns();
    lat_infer.record(mono_ns() - t0);
    const int64_t n = out.chunk * out.dim;
    for (int64_t i = 0; i < n; ++i) {
      if (!std::isfinite(out.actions[i])) {
        ++bad_outputs;
        problem("policy " + c.policy_id + " produced a non-finite action (element " + std::to_string(i) +
                "): chunk not published");
        return;
      }
    }
    std::memcpy(chunk_payload.data(), out.actions, static_cast<size_t>(n) * sizeof(float));
    pp_msg_ActionChunk ch{};
    const int64_t dt_ns = static_cast<int64_t>(std::llround(c.action.dt_s * 1e9));
    msgs::set_header(ch.header, cfg.identity().service_id(), ++chunk_seq, src_capture_ns);
    msgs::set_string(ch.cell_id, cfg.identity().cell_id());
    msgs::set_string(ch.policy_id, c.policy_id);
    ch.epoch = epoch;
    ch.source_features_seq = src_seq;
    ch.source_capture_ns = src_capture_ns;
    ch.encoder_fingerprint = src_fp;
    ch.inference_start_ns = start_wall;
    ch.inference_end_ns = end_wall;
    ch.t0_ns = src_capture_ns;
    ch.dt_ns = dt_ns;
    ch.horizon = static_cast<uint32_t>(out.chunk);
    ch.action_dim = static_cast<uint32_t>(out.dim);
    ch.action_space = wire_space(c.action.space);
    msgs::borrow(ch.payload, chunk_payload.data(), static_cast<size_t>(n));
    const dds::Status st = chunk_writer->write(ch);
    if (st == dds::Status::kOk) {
      ++published;
      rate_out.tick(mono_ns());
      lat_capture_to_chunk.record(wall_ns() - src_capture_ns);
    } else {
      ++write_failures;
      problem(std::string("ActionChunk write failed: ") + dds::to_string(st));
    }
  }

  void publish_status(int64_t window_ns) {
    auto& r = report;
    const int64_t now = mono_ns();
    r.rate("features_in", rate_in.take(now).hz);
    r.rate("chunks_out", rate_out.take(now).hz);
    r.latency("inference", lat_infer);
    r.latency("capture_to_chunk", lat_capture_to_chunk);
    r.counter("chunks_published", published);
    r.counter("chunk_write_failures", write_failures);
    r.counter("features_refused_encoder", refused_encoder);
    r.counter("features_refused_shape", refused_shape);
    r.counter("features_stale", stale);
    r.counter("features_future_stamp", future);
    r.counter("features_duplicate", duplicates);
    r.counter("features_out_of_order", out_of_order);
    r.counter("features_missed_in_gaps", gaps);
    r.counter("features_other_cell", other_cells);
    r.counter("features_other_producer", other_producers);
    r.counter("features_invalid", features_reader->counters().invalid + features_reader->counters().too_large);
    r.counter("states_invalid", state_reader->counters().invalid + state_reader->counters().too_large);
    r.counter("goals_invalid", goal_reader->counters().invalid + goal_reader->counters().too_large);
    r.counter("episodes", episodes);
    r.counter("policy_switches", switches);
    r.counter("waiting_for_goal", waiting_goal);
    r.counter("waiting_for_state", waiting_state);
    r.counter("inference_errors", infer_errors);
    r.counter("non_finite_outputs", bad_outputs);
    r.counter("epoch", epoch);
    std::string msg = last_problem;
    last_problem.clear();
    if (msg.empty()) msg = refusal;
    if (msg.empty() && admission.active() < 0) msg = "no features from a registered encoder yet";
    r.publish(*status_writer, msg.empty() ? pp_msg_SERVICE_STATE_RUNNING : pp_msg_SERVICE_STATE_DEGRADED, msg,
              window_ns);
  }
};

PolicyService::PolicyService(const config::PolicyTrunkConfig& cfg) : impl_(std::make_unique<Impl>(cfg)) {
  Impl& m = *impl_;
  m.backend = engine::make_backend(cfg.backend(), static_cast<int>(cfg.device()), static_cast<int>(cfg.threads()),
                                   cfg.precision(), "");
  size_t max_chunk = 0;
  for (int i = 0; i < cfg.policies_size(); ++i) {
    const auto& reg = cfg.policies(i);
    Slot sl;
    sl.reg = reg;
    const int64_t t0 = mono_ns();
    try {
      sl.policy = std::make_unique<models::Policy>(reg.checkpoint_dir(), *m.backend, cfg.seed() + static_cast<uint64_t>(i));
    } catch (const Error& e) {
      throw ConfigError("policies[" + std::to_string(i) + "] (" + reg.checkpoint_dir() + "): " + e.what());
    }
    sl.policy->set_graphs(cfg.cuda_graphs());
    const auto& c = sl.policy->config();
    if (c.encoder_id != reg.encoder_id()) {
      throw ConfigError("policies[" + std::to_string(i) + "].encoder_id: \"" + reg.encoder_id() +
                        "\", but the checkpoint " + reg.checkpoint_dir() + " was trained on encoder \"" +
                        c.encoder_id + "\"");
    }
    sl.expected_fingerprint = reg.encoder_fingerprint() != 0 ? reg.encoder_fingerprint() : c.encoder_fingerprint;
    if (c.obs.proprio_dim != 0 && c.obs.proprio_dim != 7 && c.obs.proprio_dim != 8) {
      throw ConfigError("policies[" + std::to_string(i) + "]: checkpoint proprio_dim " +
                        std::to_string(c.obs.proprio_dim) +
                        ": the service feeds 7 (joint positions) or 8 (joint positions + gripper width)");
    }
    // What the franka-bridge executes (the chunk contract, pp/msgs/chunk_contract.hpp).
    if (const std::string why = msgs::chunk_shape_error(wire_space(c.action.space), static_cast<uint32_t>(c.action.chunk),
                                                        static_cast<uint32_t>(c.action.dim),
                                                        static_cast<int64_t>(std::llround(c.action.dt_s * 1e9)));
        !why.empty()) {
      throw ConfigError("policies[" + std::to_string(i) + "] (" + reg.checkpoint_dir() + "): the franka-bridge cannot execute " +
                        models::to_string(c.action.space) + " chunks of this checkpoint: " + why);
    }
    const int64_t P = c.obs.tokens_per_frame();
    sl.window = std::make_unique<FrameWindow>(c.obs.frames, P * c.obs.token_dim, c.obs.proprio_dim);
    sl.goal.assign(static_cast<size_t>(std::max<int64_t>(c.obs.goal_width() * (c.obs.goal == models::GoalKind::kImage ? P : 1), 1)), 0.0f);
    max_chunk = std::max(max_chunk, static_cast<size_t>(c.action.chunk * c.action.dim));
    // First-use work (GPU: kernel loading, reduced-precision weights) now,
    // not on the first frame.
    sl.policy->warm_up();
    spdlog::info("policy {} ({} head, T={}, P={}, D={}) for encoder {}/{} loaded and warmed from {} in {:.0f} ms", c.policy_id,
                 c.head == models::HeadKind::kVqBet ? "VQ-BeT" : "diffusion", c.obs.frames, P, c.obs.token_dim,
                 reg.encoder_id(), sl.expected_fingerprint ? hex(sl.expected_fingerprint) : std::string("any"),
                 reg.checkpoint_dir(), static_cast<double>(mono_ns() - t0) / 1e6);
    if (c.random_weights) spdlog::warn("policy {} has RANDOM weights (demo/benchmark checkpoint)", c.policy_id);
    m.slots.push_back(std::move(sl));
  }
  m.chunk_payload.assign(max_chunk, 0.0f);
  m.goal_cell = cfg.identity().cell_id() + "/goal";

  m.participant = std::make_unique<dds::Participant>(service::participant_options(cfg.identity(), cfg.dds()));
  const dds::EndpointOptions eo = service::endpoint_options(cfg.dds());
  m.features_reader = std::make_unique<dds::Reader<pp_msg_PatchFeatures>>(*m.participant,
                                                                          service::qos(cfg.dds(), "features"), eo);
  m.state_reader = std::make_unique<dds::Reader<pp_msg_RobotState>>(*m.participant, service::qos(cfg.dds(), "state"), eo);
  m.goal_reader = std::make_unique<dds::Reader<pp_msg_Goal>>(*m.participant, service::qos(cfg.dds(), "commands"), eo);
  if (cfg.use_sim_time()) {
    m.clock_reader = std::make_unique<dds::Reader<pp_msg_SimClock>>(*m.participant, service::qos(cfg.dds(), "features"), eo);
  }
  if (cfg.reset_on_episode()) {
    dds::QosSpec eq = service::qos(cfg.dds(), "commands");
    eq.depth = 64;
    m.episode_reader = std::make_unique<dds::Reader<pp_msg_EpisodeEvent>>(*m.participant, eq, eo);
  }
  const dds::QosSpec cq = service::qos(cfg.dds(), "chunks", cfg.chunk_deadline_ms(), cfg.chunk_lease_ms());
  m.chunk_writer = std::make_unique<dds::Writer<pp_msg_ActionChunk>>(*m.participant, cq, eo);
  m.status_writer = std::make_unique<dds::Writer<pp_msg_ServiceStatus>>(*m.participant);
  m.stop_guard = std::make_unique<dds::GuardCondition>(*m.participant);
}

PolicyService::~PolicyService() = default;

void PolicyService::stop() noexcept {
  impl_->stop = true;
  if (impl_->stop_guard) impl_->stop_guard->trigger();
}

int PolicyService::run() {
  Impl& m = *impl_;
  dds::WaitSet ws(*m.participant);
  ws.on_data(*m.features_reader, [&] {
    // Everything queued goes into the window; inference runs once, on the
    // newest frame (a backlog is never worked off sample by sample).
    m.features_reader->take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) { m.on_features(s); });
    m.infer();
  });
  ws.on_data(*m.state_reader, [&] {
    m.state_reader->take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) {
      if (m.cfg.identity().cell_id() != s.cell_id) return;
      m.state = s;
      m.have_state = true;
      m.state_rx_ns = mono_ns();
    });
  });
  ws.on_data(*m.goal_reader, [&] {
    m.goal_reader->take_each([&](const pp_msg_Goal& g, const dds_sample_info_t&) { m.on_goal(g); });
  });
  if (m.clock_reader) {
    ws.on_data(*m.clock_reader, [&] {
      m.clock_reader->take_each([&](const pp_msg_SimClock& c, const dds_sample_info_t&) {
        m.sim_now_ns = std::max(m.sim_now_ns, c.now_ns);
      });
    });
  }
  if (m.episode_reader) {
    ws.on_data(*m.episode_reader, [&] {
      m.episode_reader->take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) { m.on_episode(e); });
    });
  }
  ws.on_guard(*m.stop_guard, [&] { m.stop_guard->reset(); });
  const int64_t status_period = static_cast<int64_t>(m.cfg.status_period_s() * 1e9);
  int64_t next_status = mono_ns() + status_period;
  spdlog::info("serving {} polic{} for cell {}", m.slots.size(), m.slots.size() == 1 ? "y" : "ies",
               m.cfg.identity().cell_id());
  while (!m.stop) {
    ws.dispatch(std::max<int64_t>(1, next_status - mono_ns()));
    if (mono_ns() >= next_status) {
      next_status += status_period;
      if (next_status < mono_ns()) next_status = mono_ns() + status_period;
      m.publish_status(status_period);
    }
  }
  spdlog::info("stopping: {} chunks published, {} features refused (encoder {}, shape {}), {} stale", m.published,
               m.refused_encoder + m.refused_shape, m.refused_encoder, m.refused_shape, m.stale);
  return 0;
}

}  // namespace pp::policy_trunk
