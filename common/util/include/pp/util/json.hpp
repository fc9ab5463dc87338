#pragma once
/// @file
/// Reading JSON that comes from outside (config.json, preprocessor configs,
/// safetensors headers, checkpoint configs): every failure becomes a pp::Error
/// that names the origin, and nothing a file holds can crash the reader.
///
/// nlohmann::json alone has three ways out that its callers missed: a number
/// that overflows (`1e999`) throws out_of_range, not parse_error; invalid
/// UTF-8 in a string throws type_error when the value is dumped into a
/// message; and a deeply nested document overflows the stack when it is
/// dumped or compared. parse() rejects nesting deeper than `max_depth` before
/// nlohmann sees the text and maps every nlohmann exception to pp::Error;
/// excerpt() is the one way to quote a value in a message.

#include <nlohmann/json_fwd.hpp>
#include <string>
#include <string_view>

namespace pp::json {

/// Nesting allowed by default: the project's files use at most 4 levels.
inline constexpr int kMaxDepth = 64;

/// Parses `text`; throws pp::Error "ORIGIN: invalid JSON: ..." (syntax, number
/// overflow, bad UTF-8, or "nested deeper than N levels at byte B").
nlohmann::json parse(std::string_view text, const std::string& origin, int max_depth = kMaxDepth);

/// Reads the file at `path` and parses it (origin = path); "PATH: cannot open" when it cannot be read.
nlohmann::json parse_file(const std::string& path, int max_depth = kMaxDepth);

/// `v` as compact JSON for an error message: invalid UTF-8 replaced, cut to
/// about `max_chars` with "..." (a value can be megabytes long).
std::string excerpt(const nlohmann::json& v, size_t max_chars = 160);

}  // namespace pp::json
