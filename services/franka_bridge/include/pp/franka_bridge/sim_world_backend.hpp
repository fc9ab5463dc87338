#pragma once
/// @file
/// SimWorldBackend: the robot of a simulated cell (services/sim_world)
/// behind the RobotBackend seam, over DDS, the way libfranka reaches a real
/// Franka over UDP: the world sends SimRobotState every control cycle, the
/// backend calls the controller with it (its stamp is "now": the
/// simulation's clock in simulated time) and answers with the
/// SimJointCommand of that cycle. A state sent again (the world re-sends
/// when an answer was lost) gets the same answer again. Chunks the bridge
/// decided on (accepted or refused) are acknowledged to the world
/// (chunk_capture_ns), which in simulated time waits for them.

#include <memory>
#include <string>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/franka_bridge/robot.hpp"

namespace pp::franka_bridge {

class SimWorldBackend final : public RobotBackend {
 public:
  /// `wait_ms`: how long read() waits for the world's first state.
  SimWorldBackend(dds::Participant& participant, std::string cell_id, std::string source_id,
                  const dds::EndpointOptions& options, int64_t period_ns, double wait_ms);
  ~SimWorldBackend() override;

  const char* name() const noexcept override { return "SimWorld"; }
  /// The world's newest state; waits for the first one (throws pp::Error
  /// naming the cell when no world answers within wait_ms).
  RobotSample read() override;
  void run(CycleHandler& handler) override;
  bool recover() override;
  void stop() noexcept override;
  int64_t period_ns() const noexcept override { return period_ns_; }
  int64_t clock_ns() const noexcept override;
  void on_chunk_decided(int64_t source_capture_ns) noexcept override;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int64_t period_ns_;
};

}  // namespace pp::franka_bridge
