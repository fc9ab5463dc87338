// GraphCache (pp/engine/graph_cache.hpp): eager once, then record and replay.

#include "pp/engine/graph_cache.hpp"

#include <exception>
#include <utility>

#include "pp/util/error.hpp"

#if PP_ENGINE_HAVE_SPDLOG
#include <spdlog/spdlog.h>
#else
#include <cstdio>
#endif

namespace pp::engine {

namespace {
void warn_once(const std::string& backend, const std::string& why) {
#if PP_ENGINE_HAVE_SPDLOG
  spdlog::warn("graphs: recording on the {} backend failed, running eagerly from now on: {}", backend, why);
#else
  std::fprintf(stderr, "graphs: recording on the %s backend failed, running eagerly from now on: %s\n",
               backend.c_str(), why.c_str());
#endif
}
}  // namespace

// The seam's default (backend.hpp): a backend without graphs never made one.
void Backend::replay(Graph& g) {
  (void)g;
  throw Error(std::string("backend ") + name() + ": replay() of a graph, but this backend records none");
}

GraphCache::GraphCache(Backend& backend, bool enabled)
    : backend_(backend), state_(enabled ? State::kOn : State::kOff), reason_(enabled ? "" : "disabled") {}

GraphCache::~GraphCache() = default;

void GraphCache::eager(const std::function<void()>& enqueue) {
  ++eager_;
  enqueue();
}

void GraphCache::run(uint64_t key, const std::function<void()>& enqueue) {
  if (state_ != State::kOn) return eager(enqueue);
  auto it = entries_.find(key);
  if (it == entries_.end()) {
    entries_.emplace(key, Entry{});
    return eager(enqueue);
  }
  if (it->second.graph != nullptr) {
    backend_.replay(*it->second.graph);
    ++replays_;
    return;
  }
  std::unique_ptr<Graph> g;
  try {
    g = backend_.record(enqueue);
  } catch (const std::exception& e) {
    state_ = State::kFailed;
    reason_ = e.what();
    warn_once(backend_.name(), reason_);
    clear();
    return eager(enqueue);
  }
  if (g == nullptr) {
    state_ = State::kUnsupported;
    reason_ = "the backend has no graphs";
    clear();
    return eager(enqueue);
  }
  Graph& recorded = *g;
  it->second.graph = std::move(g);
  ++graphs_;
  backend_.replay(recorded);
  ++replays_;
}

void GraphCache::clear() noexcept {
  entries_.clear();
  graphs_ = 0;
}

}  // namespace pp::engine
