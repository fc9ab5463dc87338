#pragma once
/// @file
/// Service configuration: a protobuf message read from a text-format file,
/// overridden by command-line `--set field.path=value`, then validated once
/// against the rules in the schema (pp/config/options.proto). Every error
/// names the file, the field path, what was expected and what was found, and
/// all errors of a file are reported together.

#include <google/protobuf/message.h>

#include <string>
#include <vector>

#include "pp/util/error.hpp"

namespace pp::config {

/// Parses `path` (protobuf text format) into `msg`. Unknown fields, unknown
/// enum values and syntax errors throw pp::ConfigError with file:line:column
/// and, for a misspelt field, the closest valid name.
void parse_file(const std::string& path, google::protobuf::Message& msg);

/// Same for text held in memory; `origin` names it in errors.
void parse_text(const std::string& text, const std::string& origin, google::protobuf::Message& msg);

/// Applies one "a.b[2].c=value" override. Throws pp::ConfigError naming
/// the flag when the path or value does not fit the schema.
void apply_override(const std::string& assignment, google::protobuf::Message& msg);

/// Checks every (pp.config.rule) of the schema and resolves `path: true`
/// fields against `base_dir` (rewriting them as absolute paths). Throws
/// pp::ConfigError listing every violation, each as
/// "<origin>: <field.path>: expected <rule>, got <value>".
void validate(google::protobuf::Message& msg, const std::string& origin, const std::string& base_dir);

/// parse_file + apply_override for each + validate, the start-up sequence of
/// every service.
void load(const std::string& path, const std::vector<std::string>& overrides, google::protobuf::Message& msg);

/// The message as text format, for logging the effective config at start-up.
std::string to_text(const google::protobuf::Message& msg);

}  // namespace pp::config
