#!/usr/bin/env python3
"""Keeps a run's training episodes in the repository, small: RUN_DIR/episodes.csv rounded
(return to 0.01, final distance to 0.1 mm, cycle times to 1 us; every row and column kept)
and xz-compressed into OUT_DIR/<experiment>/<run>/episodes.csv.xz, so that `armrl plot`
can draw the curves again after the run directory is gone:

    python3 keep_episodes.py RUN_DIR... --out deploy/results/grid-main/episodes
    # later: xz -dk OUT_DIR/*/*/episodes.csv.xz && armrl plot OUT_DIR/<experiment>/* ...

(armrl plot names a curve after a run's parent directory, so the layout is kept.)
"""
import argparse
import csv
import io
import lzma
import os

ROUND = {"wall_time_s": 2, "return": 2, "final_distance_m": 4, "cycle_time_mean_us": 0, "cycle_time_max_us": 0}


def fmt(v: str, digits: int) -> str:
    try:
        x = round(float(v), digits)
    except ValueError:
        return v
    return str(int(x)) if digits == 0 else repr(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--experiment", help="the curve's name (default: the run's parent directory)")
    a = ap.parse_args()
    for run in a.runs:
        run = os.path.normpath(run)
        exp = a.experiment or os.path.basename(os.path.dirname(run))
        stamp = os.path.basename(run)
        with open(os.path.join(run, "episodes.csv"), newline="") as f:
            rows = list(csv.reader(f))
        head = rows[0]
        digits = [ROUND.get(c) for c in head]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(head)
        for r in rows[1:]:
            w.writerow([v if d is None else fmt(v, d) for v, d in zip(r, digits)])
        dest = os.path.join(a.out, exp, stamp)
        os.makedirs(dest, exist_ok=True)
        with lzma.open(os.path.join(dest, "episodes.csv.xz"), "wt", preset=9) as f:
            f.write(buf.getvalue())
        print(f"{run}: {len(rows) - 1} episodes -> {dest}/episodes.csv.xz "
              f"({os.path.getsize(os.path.join(dest, 'episodes.csv.xz')) / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
