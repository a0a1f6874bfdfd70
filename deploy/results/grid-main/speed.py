#!/usr/bin/env python3
"""How fast each grid run learns, from its kept training episodes: the env steps (summed over
actors) at which the median final distance of the training episodes in a 0.5M-step window
first falls to 2 cm and to 1 cm (training episodes act with the stochastic policy, so these
come later than the deterministic evaluation would show). One line per run, then per row the
seeds' figures:

    python3 deploy/results/grid-main/speed.py [--markdown]
"""
import csv
import glob
import io
import lzma
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
WINDOW = 500_000


def first_below(rows, cm):
    """Env steps at the end of the first window whose median final distance is <= cm."""
    window, start = [], 0
    for steps, dist in rows:
        if steps >= start + WINDOW:
            if window and statistics.median(window) <= cm / 100:
                return start + WINDOW
            start += WINDOW * ((steps - start) // WINDOW)
            window = []
        window.append(dist)
    return None


def run_rows(path):
    text = lzma.open(path, "rt").read()
    rows = list(csv.DictReader(io.StringIO(text)))
    # Env steps summed over actors when each episode ended: the row order is the run's.
    per_actor, out = {}, []
    for r in rows:
        per_actor[r["actor_id"]] = int(r["actor_env_steps"])
        out.append((sum(per_actor.values()), float(r["final_distance_m"])))
    return out


def main():
    md = "--markdown" in sys.argv
    table = {}
    for path in sorted(glob.glob(os.path.join(HERE, "episodes", "*", "*", "episodes.csv.xz"))):
        exp = os.path.basename(os.path.dirname(os.path.dirname(path)))
        rows = run_rows(path)
        two, one = first_below(rows, 2), first_below(rows, 1)
        table.setdefault(exp, []).append((two, one))
        if not md:
            print(f"{exp} {os.path.basename(os.path.dirname(path))}: 2 cm at {two}, 1 cm at {one}")
    fmt = lambda v: "never" if v is None else f"{v / 1e6:.1f}M"
    if md:
        print("| row | median <= 2 cm at (seeds) | median <= 1 cm at (seeds) |")
        print("|---|---|---|")
    for exp, runs in table.items():
        two = " / ".join(fmt(t) for t, _ in runs)
        one = " / ".join(fmt(o) for _, o in runs)
        print(f"| {exp} | {two} | {one} |" if md else f"{exp}: 2 cm {two}; 1 cm {one}")


if __name__ == "__main__":
    main()
