#!/usr/bin/python3
"""Plots a latency report written by `ppctl latency --out DIR` or by the
loopback demo (RUN_DIR/latency): DIR/latency_hist.png, one histogram per
pipeline stage, and DIR/latency_timeline.png, every stage sample over time.

    tools/plot_latency.py DIR [--cell CELL]

Reads DIR/latency.json (the table: per cell and stage count, p50, p90, p99,
max, mean in ms) and DIR/timeline.csv (t_s,cell,stage,ms). Needs Debian's
python3-matplotlib.
"""
import argparse
import csv
import json
import os
import sys


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir")
    ap.add_argument("--cell", help="the cell to plot (default: the first in latency.json)")
    a = ap.parse_args()
    jpath, cpath = os.path.join(a.dir, "latency.json"), os.path.join(a.dir, "timeline.csv")
    try:
        with open(jpath) as f:
            report = json.load(f)
    except (OSError, ValueError) as e:
        sys.exit(f"plot_latency: {jpath}: {e}")
    stages = [(s["key"], s["title"]) for s in report.get("stages", [])]
    cells = list(report.get("cells", {}).keys())
    if not cells:
        sys.exit(f"plot_latency: {jpath}: no cell has samples")
    cell = a.cell or cells[0]
    if cell not in cells:
        sys.exit(f"plot_latency: {jpath}: no cell '{cell}' (cells: {', '.join(cells)})")
    samples = {k: ([], []) for k, _ in stages}
    try:
        with open(cpath, newline="") as f:
            for i, row in enumerate(csv.DictReader(f)):
                if row.get("cell") != cell or row.get("stage") not in samples:
                    continue
                try:
                    t, v = float(row["t_s"]), float(row["ms"])
                except (KeyError, ValueError):
                    sys.exit(f"plot_latency: {cpath}: line {i + 2}: expected t_s,cell,stage,ms numbers, got {row}")
                samples[row["stage"]][0].append(t)
                samples[row["stage"]][1].append(v)
    except OSError as e:
        sys.exit(f"plot_latency: {cpath}: {e}")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [(k, title) for k, title in stages if samples[k][1]]
    if not shown:
        sys.exit(f"plot_latency: {cpath}: no samples for cell '{cell}'")
    cols = 3
    rows = (len(shown) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.2 * rows), squeeze=False)
    table = report["cells"][cell]
    for ax, (k, title) in zip(axes.flat, shown):
        v = samples[k][1]
        ax.hist(v, bins=40, color="#4477aa")
        s = table.get(k, {})
        for name, color in (("p50_ms", "#228833"), ("p99_ms", "#cc3311")):
            if name in s:
                ax.axvline(s[name], color=color, linestyle="--", linewidth=1, label=f"{name[:3]} {s[name]:.2f}")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("ms")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(shown):]:
        ax.axis("off")
    fig.suptitle(f"Per-stage latency, cell {cell}, {report.get('duration_s', 0):.0f} s")
    fig.tight_layout()
    hist = os.path.join(a.dir, "latency_hist.png")
    fig.savefig(hist, dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(11, 4.5))
    for k, title in shown:
        t, v = samples[k]
        ax.plot(t, v, ".", markersize=3, label=title)
    ax.set_yscale("log")
    ax.set_xlabel("time since the first sample (s)")
    ax.set_ylabel("ms (log)")
    ax.set_title(f"Stage latencies over time, cell {cell}")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    timeline = os.path.join(a.dir, "latency_timeline.png")
    fig.savefig(timeline, dpi=90)
    plt.close(fig)
    print(f"wrote {hist} and {timeline}")


if __name__ == "__main__":
    main()
