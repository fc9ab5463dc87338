#!/usr/bin/python3
"""Plots of pp_eval results.

One results.json: rollout outcomes (simulated seconds per rollout, green
success / red failure) and the latency distributions (policy inference,
frame-to-chunk). Several: success rate with its 95 % Wilson interval per
result, labelled "task / head / observation" where the checkpoint's
policy id says so (tools/eval/run_comparison.sh names them TASK_HEAD_OBS_ENCODER), e.g. the patches / CLS / pool
comparison of RESULTS.md.

  plot_eval.py --out results.png RESULTS.json [RESULTS.json ...] [--title T]
"""
import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def label_of(r):
    """"task\nhead observation" from a policy id TASK_HEAD_OBS_ENCODER
    (tools/eval/run_comparison.sh names them so), else the checkpoint's head
    type, else the policy id."""
    pid, task = r.get("policy_id", ""), r["task"]
    if pid.startswith(task + "_"):
        head, _, rest = pid[len(task) + 1:].partition("_")
        obs = next((o for o in ("patches_all", "patches", "cls", "pool") if rest.startswith(o + "_")), None)
        if obs:
            tag = rest[len(obs) + 1:].split("_", 1)
            extra = f" [{tag[1]}]" if len(tag) > 1 else ""
            return f"{task}{extra}\n{head} {obs}" + (" (real time)" if r.get("time") == "realtime" else "")
    try:
        with open(os.path.join(r["checkpoint"], "config.json")) as f:
            return f"{task}\n{json.load(f)['head']['type']}"
    except (OSError, ValueError, KeyError):
        return f"{task}\n{pid}"


def single(r, out, title):
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    rs = r["rollouts"]
    xs = list(range(1, len(rs) + 1))
    ax[0].bar(xs, [x["sim_s"] for x in rs], color=["tab:green" if x["success"] else "tab:red" for x in rs])
    ax[0].set_xlabel("rollout")
    ax[0].set_ylabel("simulated s until the episode ended")
    lo, hi = r["ci95"]
    ax[0].set_title(f"{r['task']}: {r['successes']}/{r['ended']} successes "
                    f"({100 * r['success_rate']:.0f} %, 95 % CI {100 * lo:.0f}-{100 * hi:.0f} %)", fontsize=9)
    inf = [v for x in rs for v in [x["inference_ms"]["p50"]]]
    e2e = [v for x in rs for v in [x.get("frame_to_chunk_ms", {}).get("p50", 0)]]
    ax[1].plot(xs, inf, "o-", label="policy inference p50")
    ax[1].plot(xs, e2e, "s-", label="frame-to-chunk p50")
    ax[1].plot(xs, [x.get("frame_to_chunk_ms", {}).get("max", 0) for x in rs], "^:", label="frame-to-chunk max")
    ax[1].set_xlabel("rollout")
    ax[1].set_ylabel("ms (wall)")
    ax[1].legend(fontsize=8)
    ax[1].set_title(f"latency ({r['time']} time)", fontsize=9)
    fig.suptitle(title or f"pp_eval {r.get('policy_id', '')} on {os.path.basename(r.get('encoder', ''))}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def compare(rs, out, title):
    fig, ax = plt.subplots(figsize=(max(6, 1.8 * len(rs)), 4))
    xs = range(len(rs))
    rates = [100 * r["success_rate"] for r in rs]
    err = [[100 * (r["success_rate"] - r["ci95"][0]) for r in rs], [100 * (r["ci95"][1] - r["success_rate"]) for r in rs]]
    ax.bar(xs, rates, yerr=err, capsize=4, color="tab:blue")
    for x, r in zip(xs, rs):
        ax.text(x, 100 * r["ci95"][1] + 2, f"{r['successes']}/{r['ended']}", ha="center", fontsize=8)
    ax.set_xticks(list(xs))
    ax.set_xticklabels([label_of(r) for r in rs], fontsize=8)
    ax.set_ylabel("success % (95 % Wilson CI)")
    ax.set_ylim(0, 100)
    ax.set_title(title or "closed-loop success", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--title")
    a = ap.parse_args()
    rs = []
    for p in a.results:
        with open(p) as f:
            rs.append(json.load(f))
    if len(rs) == 1:
        single(rs[0], a.out, a.title)
    else:
        compare(rs, a.out, a.title)
    print(f"plot_eval: wrote {a.out}")


if __name__ == "__main__":
    main()
