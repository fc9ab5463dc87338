#pragma once
// Shared by the fuzz targets (tests/fuzz/README.md): each defines
// LLVMFuzzerTestOneInput; built with libFuzzer (tools/fuzz.sh, clang) or
// with replay_main.cpp, which runs committed corpora in the ordinary test
// suite (ctest Fuzz.*).
//
// A target may let pp::Error (and its subclasses) escape: that is the
// documented failure of every reader. Anything else (another exception, a
// crash, a sanitizer report) is a finding.

#include <cstddef>
#include <cstdint>
#include <string>

namespace pp::fuzz {

/// A private folder for files the readers need a path for (created once per process).
const std::string& scratch_dir();

/// Writes `size` bytes to scratch_dir()/name and returns the path.
std::string write_scratch(const std::string& name, const uint8_t* data, size_t size);

}  // namespace pp::fuzz

#define PP_FUZZ_TARGET extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size)
