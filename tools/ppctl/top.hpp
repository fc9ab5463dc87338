#pragma once
// ppctl top (the live terminal view) and ppctl latency (the latency report).

#include "../common/shutdown.hpp"
#include "pp/dds/participant.hpp"
#include "pp/util/args.hpp"

namespace pp::tools {

/// Redraws Monitor::screen() every --period-s (1) until q, Ctrl-C, --count
/// screens or --timeout-s. On a terminal: the alternate screen, keys read
/// without Enter, the terminal restored on every exit path. Otherwise
/// (piped): each screen printed after a "--- screen N" line.
int cmd_top(pp::dds::Participant& participant, const pp::Args& args, Shutdown& shutdown);

/// Watches for --seconds (10), then writes OUT/latency.json and
/// OUT/timeline.csv, prints the stage table and, unless --no-plot, runs
/// tools/plot_latency.py for OUT/latency_hist.png and OUT/latency_timeline.png.
/// Exit 1 when no stage sample arrived.
int cmd_latency(pp::dds::Participant& participant, const pp::Args& args, Shutdown& shutdown);

}  // namespace pp::tools
