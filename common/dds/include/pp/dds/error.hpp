#pragma once
/// @file
/// Errors of the DDS layer. Entity creation and other set-up throw DdsError
/// (with what was being created, on which topic/domain, and Cyclone's return
/// code); the per-sample path returns pp::dds::Status instead.

#include <dds/dds.h>

#include <string>

#include "pp/util/error.hpp"

namespace pp::dds {

/// A DDS set-up call failed. what() names the operation, its context and
/// Cyclone's error text; code() is the dds_return_t.
class DdsError : public pp::Error {
 public:
  DdsError(const std::string& context, dds_return_t code);
  dds_return_t code() const noexcept { return code_; }

 private:
  dds_return_t code_;
};

/// Throws DdsError(context, rc) when rc is negative; returns rc otherwise.
dds_return_t check(dds_return_t rc, const std::string& context);

/// Result of a hot-path operation. Never thrown.
enum class Status {
  kOk,         ///< done
  kTimeout,    ///< nothing happened within the timeout (or a reliable write blocked too long)
  kTooLarge,   ///< the sample exceeds the endpoint's configured maximum size; not sent / dropped
  kInvalid,    ///< the sample failed its type's checks (shape, NaN, ...); not sent / dropped
  kError,      ///< DDS returned an error; see the rate-limited log
};
const char* to_string(Status s) noexcept;

}  // namespace pp::dds
