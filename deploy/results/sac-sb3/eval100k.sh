#!/bin/sh
# Evaluates each run's checkpoint at 95,000 updates (100k env steps: 5,000 random steps come
# first) on 100 fresh episodes, as `armrl sweep` evaluates the final one:
#   sh deploy/results/sac-sb3/eval100k.sh RUN_DIR...
set -e
for run in "$@"; do
    armrl eval "$run" --checkpoint "$run/checkpoints/sac-0000095000.safetensors" --episodes 100 --no-mcap
done
