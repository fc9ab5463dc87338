// libfranka backend (PP_LIBFRANKA builds only). Untested here: no libfranka,
// no robot. The control callback runs on libfranka's real-time thread and
// only calls the CycleHandler (itself real-time safe); the gripper, whose
// libfranka calls block, runs on its own thread.

#include "pp/franka_bridge/libfranka_backend.hpp"

#include <franka/exception.h>
#include <franka/gripper.h>
#include <franka/robot.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <thread>

#include "patch_policy.h"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace pp::franka_bridge {

namespace {

class LibfrankaBackend final : public RobotBackend {
 public:
  explicit LibfrankaBackend(const std::string& ip) try : robot_(ip), gripper_(ip) {
    // Conservative collision thresholds (Nm / N), as libfranka's examples set them.
    robot_.setCollisionBehavior({{20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0}}, {{20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0}},
                                {{20.0, 20.0, 20.0, 25.0, 25.0, 25.0}}, {{20.0, 20.0, 20.0, 25.0, 25.0, 25.0}});
  } catch (const franka::Exception& e) {
    throw Error("libfranka: cannot connect to the robot at " + ip + ": " + e.what());
  }
  ~LibfrankaBackend() override {
    stop();
    gripper_stop_ = true;
    if (gripper_thread_.joinable()) gripper_thread_.join();
  }
  const char* name() const noexcept override { return "libfranka"; }
  int64_t period_ns() const noexcept override { return 1'000'000; }

  RobotSample read() override {
    const franka::RobotState s = robot_.readOnce();
    RobotSample out;
    fill(s, out);
    out.gripper_width_m = gripper_.readOnce().width;
    return out;
  }

  bool recovers_itself() const noexcept override { return true; }

  void run(CycleHandler& handler) override {
    // stop_ is not cleared: a stop() that came before run() still counts.
    gripper_stop_ = false;
    gripper_thread_ = std::thread([this] { gripper_loop(); });
    while (!stop_) {
      try {
        robot_.control([&](const franka::RobotState& s, franka::Duration) -> franka::JointPositions {
          RobotSample sample;
          fill(s, sample);
          sample.gripper_width_m = gripper_width_.load(std::memory_order_relaxed);
          JointCommand cmd;
          const bool more = handler.on_cycle(sample, wall_ns(), cmd);
          gripper_target_.store(cmd.gripper_width_m, std::memory_order_relaxed);
          franka::JointPositions out(cmd.q);
          if (!more || stop_) return franka::MotionFinished(out);
          return out;
        });
      } catch (const franka::ControlException& e) {
        // A reflex: tell the handler (one cycle with an error flag), then
        // recover and resume control from where the robot stopped.
        RobotSample sample = read();
        sample.error_flags = pp_msg_ROBOT_ERROR_REFLEX;
        JointCommand ignored;
        handler.on_cycle(sample, wall_ns(), ignored);
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
        if (!recover()) throw Error(std::string("libfranka: error recovery failed after: ") + e.what());
      } catch (const franka::NetworkException& e) {
        throw Error(std::string("libfranka: connection to the robot lost: ") + e.what());
      }
    }
    gripper_stop_ = true;
    gripper_thread_.join();
  }

  bool recover() override {
    try {
      robot_.automaticErrorRecovery();
      return true;
    } catch (const franka::Exception&) {
      return false;
    }
  }
  void stop() noexcept override { stop_ = true; }

 private:
  static void fill(const franka::RobotState& s, RobotSample& out) {
    out.q = s.q;
    out.dq = s.dq;
    out.tau = s.tau_J;
    out.error_flags = static_cast<bool>(s.current_errors) ? pp_msg_ROBOT_ERROR_REFLEX : 0;
  }

  void gripper_loop() {
    double sent = -1;
    while (!gripper_stop_) {
      const double target = gripper_target_.load(std::memory_order_relaxed);
      if (std::fabs(target - sent) > 0.002) {
        try {
          gripper_.move(target, 0.1);  // blocks until reached
          sent = target;
        } catch (const franka::Exception&) {
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
      } else {
        std::this_thread::sleep_for(std::chrono::milliseconds(10));
      }
      try {
        gripper_width_.store(gripper_.readOnce().width, std::memory_order_relaxed);
      } catch (const franka::Exception&) {
      }
    }
  }

  franka::Robot robot_;
  franka::Gripper gripper_;
  std::atomic<bool> stop_{false}, gripper_stop_{false};
  std::atomic<double> gripper_target_{0.04}, gripper_width_{0.04};
  std::thread gripper_thread_;
};

}  // namespace

std::unique_ptr<RobotBackend> make_libfranka_backend(const std::string& robot_ip) {
  return std::make_unique<LibfrankaBackend>(robot_ip);
}

}  // namespace pp::franka_bridge
