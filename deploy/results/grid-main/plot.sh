#!/bin/sh
# The grid's figures (issue 31 part 4): the kept training episodes of every run unpacked into
# a runs tree (one directory per experiment, one run per seed), then `armrl plot` of the final
# distance against env steps, the mean over the 3 seeds with its 95 % band, one figure per
# comparison the paper makes:
#
#     sh deploy/results/grid-main/plot.sh [ARMRL]      (ARMRL: the binary, default armrl)
set -eu
armrl=${1:-armrl}
here=$(cd "$(dirname "$0")" && pwd)
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
for kept in "$here"/episodes/*/*/episodes.csv.xz; do
    run=$(dirname "$kept")
    exp=$(basename "$(dirname "$run")")
    mkdir -p "$tree/$exp/$(basename "$run")"
    xz -dc "$kept" > "$tree/$exp/$(basename "$run")/episodes.csv"
done
plot() {
    out=$1
    shift
    runs=""
    for exp in "$@"; do
        runs="$runs $(ls -d "$tree/$exp"/*/)"
    done
    # shellcheck disable=SC2086
    "$armrl" plot --metric final_distance -o "$here/$out.png" $runs
}
plot cube-near-modes main-cube-jointvel-near main-cube-jointpos-near main-cube-eevel-near main-cube-eepos-near
plot sphere-near main-sphere-jointvel-near main-sphere-jointpos-near
plot cube-far-modes main-cube-jointvel-far main-cube-eevel-far main-cube-eepos-far
plot features-near main-cube-eevel-near main-cube-eevel-near-simple main-cube-eepos-near main-cube-eepos-near-simple
