#!/bin/sh
# Seed 001's Figs. 6-9 from the grid's kept training episodes (deploy/results/grid-main/:
# 3 seeds per row, the main job's learner and budget, 20M env steps): each run's
# episodes.csv unpacked into a runs tree named by its row, then one command draws them all:
#
#     sh deploy/results/paper/make.sh [ARMRL]      (ARMRL: the binary, default armrl)
#
# which runs `armrl plot --paper pusher -o deploy/results/paper TREE`.
set -eu
armrl=${1:-armrl}
here=$(cd "$(dirname "$0")" && pwd)
kept="$here/../grid-main/episodes"
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
for f in "$kept"/*/*/episodes.csv.xz; do
    run=$(dirname "$f")
    exp=$(basename "$(dirname "$run")")
    mkdir -p "$tree/$exp/$(basename "$run")"
    xz -dc "$f" > "$tree/$exp/$(basename "$run")/episodes.csv"
done
"$armrl" plot --paper pusher -o "$here" "$tree"
