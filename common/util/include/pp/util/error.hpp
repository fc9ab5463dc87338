#pragma once
/// @file
/// The project's exception base. Set-up and configuration errors throw a
/// subclass of pp::Error whose message names what was being done (the file,
/// field, topic, ...), what was expected and what was found. Hot paths never
/// throw; they return status values (see pp::dds::Status in pp/dds/error.hpp).

#include <stdexcept>
#include <string>

namespace pp {

/// Base of every exception thrown by this project.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what) : std::runtime_error(what) {}
};

/// A configuration file, field or command-line flag is wrong.
class ConfigError : public Error {
 public:
  using Error::Error;
};

}  // namespace pp
