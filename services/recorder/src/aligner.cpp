#include "pp/recorder/aligner.hpp"

#include <algorithm>
#include <cstdio>

namespace pp::recorder {

Aligner::Aligner(std::vector<std::string> cameras, AlignOptions options)
    : cameras_(std::move(cameras)), o_(options), frames_(cameras_.size()), last_capture_(cameras_.size(), 0) {}

void Aligner::begin(int64_t start_ns) {
  start_ = start_ns;
  now_ = decided_ = INT64_MIN;
  first_capture_ = 0;
  for (auto& f : frames_) f.clear();
  std::fill(last_capture_.begin(), last_capture_.end(), 0);
  states_.clear();
  used_.clear();  // chunks stay: one decided before the episode's start may execute in it
  last_action_.clear();
  stopped_.reset();
  n_ = {};
}

void Aligner::add_frame(size_t camera, Frame&& f) {
  ++n_.frames;
  if (f.capture_ns < start_) {
    ++n_.outside;
    return;
  }
  // Decided already: the reference camera's candidates up to decided_,
  // the others' frames that could have matched them.
  const int64_t limit = camera == 0 ? decided_ : decided_ - o_.sync_tolerance_ns;
  if (decided_ != INT64_MIN && f.capture_ns <= limit) {
    ++n_.late;
    return;
  }
  if (camera == 0 && (first_capture_ == 0 || f.capture_ns < first_capture_)) first_capture_ = f.capture_ns;
  last_capture_[camera] = std::max(last_capture_[camera], f.capture_ns);
  now_ = std::max(now_, f.capture_ns);
  auto& q = frames_[camera];
  auto it = std::upper_bound(q.begin(), q.end(), f.capture_ns,
                             [](int64_t t, const Frame& x) { return t < x.capture_ns; });
  if (it != q.begin() && std::prev(it)->capture_ns == f.capture_ns) return;  // duplicate
  q.insert(it, std::move(f));
  check_cameras();
}

void Aligner::add_state(const State& s) {
  ++n_.states;
  if (decided_ != INT64_MIN && s.stamp_ns <= decided_ - o_.state_tolerance_ns) {
    ++n_.late;
    return;
  }
  now_ = std::max(now_, s.stamp_ns);
  auto it = std::upper_bound(states_.begin(), states_.end(), s.stamp_ns,
                             [](int64_t t, const State& x) { return t < x.stamp_ns; });
  states_.insert(it, s);
  check_cameras();
}

void Aligner::add_chunk(Chunk&& c) {
  ++n_.chunks;
  const uint64_t seq = c.seq;
  chunks_[seq] = std::move(c);
  while (chunks_.size() > 1024) {
    const uint64_t old = chunks_.begin()->first;
    if (used_.count(old) != 0) break;  // still listed in this episode
    chunks_.erase(chunks_.begin());
  }
}

void Aligner::check_cameras() {
  if (stopped_ || now_ == INT64_MIN) return;
  for (size_t c = 0; c < cameras_.size(); ++c) {
    const int64_t last = last_capture_[c] != 0 ? last_capture_[c] : start_;
    if (now_ - last > o_.camera_timeout_ns) {
      char b[256];
      std::snprintf(b, sizeof b, "camera %s sent no frame for %.2f s (stamp time; last %s at %.3f s of the episode)",
                    cameras_[c].c_str(), static_cast<double>(now_ - last) * 1e-9,
                    last_capture_[c] != 0 ? "frame" : "start", static_cast<double>(last - start_) * 1e-9);
      stopped_ = b;
      return;
    }
  }
}

const Frame* Aligner::nearest(size_t camera, int64_t t) const {
  const Frame* best = nullptr;
  int64_t bd = INT64_MAX;
  for (const Frame& f : frames_[camera]) {
    const int64_t d = f.capture_ns > t ? f.capture_ns - t : t - f.capture_ns;
    if (d < bd) {
      bd = d;
      best = &f;
    }
    if (f.capture_ns > t) break;
  }
  return bd <= o_.sync_tolerance_ns ? best : nullptr;
}

const State* Aligner::nearest_state(int64_t t) const {
  const State* best = nullptr;
  int64_t bd = INT64_MAX;
  for (const State& s : states_) {
    const int64_t d = s.stamp_ns > t ? s.stamp_ns - t : t - s.stamp_ns;
    if (d < bd) {
      bd = d;
      best = &s;
    }
    if (s.stamp_ns > t) break;
  }
  return bd <= o_.state_tolerance_ns ? best : nullptr;
}

std::vector<float> Aligner::action_at(const Chunk& c, int64_t t) {
  std::vector<float> a(c.dim);
  if (c.horizon == 0) return a;
  double k = c.dt_ns > 0 ? static_cast<double>(t - c.t0_ns) / static_cast<double>(c.dt_ns) : 0.0;
  k = std::clamp(k, 0.0, static_cast<double>(c.horizon - 1));
  const size_t k0 = static_cast<size_t>(k);
  const size_t k1 = std::min<size_t>(k0 + 1, c.horizon - 1);
  const double w = k - static_cast<double>(k0);
  for (uint32_t d = 0; d < c.dim; ++d) {
    a[d] = static_cast<float>((1 - w) * c.payload[k0 * c.dim + d] + w * c.payload[k1 * c.dim + d]);
  }
  return a;
}

std::vector<const Chunk*> Aligner::used_chunks() const {
  std::vector<const Chunk*> out;
  for (const auto& [seq, u] : used_) {
    auto it = chunks_.find(seq);
    if (it != chunks_.end()) out.push_back(&it->second);
  }
  return out;
}

void Aligner::poll(const std::function<void(const Sample&)>& out, bool flush, int64_t end_ns) {
  if (cameras_.empty() || stopped_) return;
  const int64_t horizon = flush ? end_ns : (now_ == INT64_MIN ? INT64_MIN : now_ - o_.reorder_window_ns);
  auto& ref = frames_[0];
  Sample s;
  s.frames.resize(cameras_.size());
  while (!ref.empty() && ref.front().capture_ns <= horizon && ref.front().capture_ns <= end_ns) {
    const Frame& f = ref.front();
    const int64_t t = f.capture_ns;
    bool ok = true;
    s.frames[0] = &f;
    for (size_t c = 1; c < cameras_.size() && ok; ++c) {
      s.frames[c] = nearest(c, t);
      ok = s.frames[c] != nullptr;
    }
    const State* st = ok ? nearest_state(t) : nullptr;
    if (!ok) {
      ++n_.no_sync;
    } else if (st == nullptr) {
      ++n_.no_state;
    } else {
      auto it = st->active_chunk_seq != 0 ? chunks_.find(st->active_chunk_seq) : chunks_.end();
      if (it != chunks_.end()) {
        s.action = action_at(it->second, t);
        s.chunk_seq = it->first;
        used_[it->first] = true;
      } else if (st->active_chunk_seq == 0 && !last_action_.empty()) {
        s.action = last_action_;  // the robot holds: the previous command stands
        s.chunk_seq = 0;
      } else {
        ++n_.no_chunk;
        ok = false;
      }
      if (ok) {
        s.t_ns = t;
        s.state = *st;
        last_action_ = s.action;
        out(s);
      }
    }
    decided_ = t;
    ref.pop_front();
  }
  // Drop what can no longer match a candidate.
  if (decided_ != INT64_MIN) {
    for (size_t c = 1; c < cameras_.size(); ++c) {
      auto& q = frames_[c];
      while (q.size() > 1 && q.front().capture_ns < decided_ - o_.sync_tolerance_ns) q.pop_front();
    }
    while (states_.size() > 1 && states_.front().stamp_ns < decided_ - o_.state_tolerance_ns) states_.pop_front();
  }
}

}  // namespace pp::recorder
