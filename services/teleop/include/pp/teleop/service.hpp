#pragma once
/// @file
/// pp_teleop: an operator's SpaceMouse, gamepad or keyboard (evdev) as a
/// chunk producer. End-effector ActionChunks (EE_ABSOLUTE_POSE) on
/// pp/action_chunk with the policy-trunk's QoS, executed by the
/// franka-bridge through its gate, envelope and watchdogs; EpisodeEvents
/// START / END on pp/episode for recorders. teleop.hpp has the rules.

#include <memory>

#include "teleop.pb.h"

namespace pp::teleop {

class TeleopService {
 public:
  /// Opens the input devices (throws pp::Error naming the device, the
  /// errno text and what to do; or that it is not of the configured kind)
  /// and the DDS endpoints.
  explicit TeleopService(const config::TeleopConfig& config);
  ~TeleopService();
  TeleopService(const TeleopService&) = delete;
  TeleopService& operator=(const TeleopService&) = delete;
  /// Until stop(): 0. 1 when the device was lost and reopen_period_ms is 0.
  int run();
  void stop() noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::teleop
