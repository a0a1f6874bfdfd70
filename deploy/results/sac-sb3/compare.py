#!/usr/bin/env python3
"""armrl's SAC files against SB3 over seeds 1..SEEDS at 100k and 200k env steps: the median of
each side's per-seed medians, their difference, and an exact two-sided permutation test of
that difference (every way of splitting the pooled seeds into two groups of the two sizes),
from the reports beside this file (pure Python):

    python3 deploy/results/sac-sb3/compare.py 6
"""
import itertools
import json
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def medians(pattern, seeds):
    out = []
    for s in seeds:
        path = os.path.join(HERE, pattern.format(s=s))
        if not os.path.exists(path):
            return None
        out.append(json.load(open(path)))
    return out


def permutation_p(a, b):
    pooled, k = a + b, len(a)
    observed = abs(statistics.median(a) - statistics.median(b))
    hits = total = 0
    for pick in itertools.combinations(range(len(pooled)), k):
        x = [pooled[i] for i in pick]
        y = [pooled[i] for i in range(len(pooled)) if i not in pick]
        hits += abs(statistics.median(x) - statistics.median(y)) >= observed - 1e-12
        total += 1
    return hits / total


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    seeds = range(1, n + 1)
    sb3 = medians("sb3-pusher-sac-200k-seed{s}.json", seeds)
    if sb3 is None:
        sys.exit(f"SB3's reports for seeds 1-{n} are not all here")
    print(f"| learner (seeds 1–{n}) | budget | median over seeds | SB3's | difference | permutation p |")
    print("|---|---|---|---|---|---|")
    for budget in ("100k", "200k"):
        theirs = [100 * (r["evals"][0] if budget == "100k" else r["final_eval"])["final_distance_m"]["median"] for r in sb3]
        for variant in ("base", "log-std-5-5", "one-actor", "inserted", "inserted-log-std"):
            reps = medians(variant + "-seed{s}-" + budget + ".json", seeds)
            if reps is None:
                continue
            ours = [100 * r["final_distance_m"]["median"] for r in reps]
            mo, mt = statistics.median(ours), statistics.median(theirs)
            print(f"| armrl `{variant}` | {budget} | {mo:.2f} cm | {mt:.2f} cm | {mo - mt:+.2f} cm | {permutation_p(ours, theirs):.2f} |")


if __name__ == "__main__":
    main()
