#pragma once
/// @file
/// Words for the enums of idl/patch_policy.idl, for logs, tools and status
/// lines ("robot decelerating", not "mode 3"). An out-of-range value (a
/// sample from a newer peer) gives "unknown".

#include "patch_policy.h"

namespace pp::msgs {

const char* name_of(pp_msg_ControlMode m) noexcept;     ///< "idle", "holding", "executing", "decelerating", "emergency stop", "fault"
const char* name_of(pp_msg_ServiceState s) noexcept;    ///< "starting", "running", "degraded", "holding", "stopping", "fault"
const char* name_of(pp_msg_EncoderState s) noexcept;    ///< "starting", "serving", "loading", "warming", "failed"
const char* name_of(pp_msg_CommandResult r) noexcept;   ///< "none", "accepted", "succeeded", "rejected", "failed"
const char* name_of(pp_msg_ActionSpace a) noexcept;     ///< "ee delta pose", "ee absolute pose", "joint position", "joint velocity"

}  // namespace pp::msgs
