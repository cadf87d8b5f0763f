#!/bin/bash
# Runs after every array task of fitts-array.sbatch has ended (submit.sh: --dependency=afterany).
# First it finishes any trial a failed or preempted shard left incomplete and rebuilds index.csv
# (complete trials are skipped), then it fits Fitts' law over all run folders.
#SBATCH --job-name=fitts-fit
#SBATCH --cpus-per-task=1
#SBATCH --time=00:30:00
#SBATCH --output=fitts-fit-%j.out
set -uo pipefail
SWEEP=${SWEEP:-configs/fitts.yaml}
OUT=${OUT:-runs/fitts}
FITTSCTL=${FITTSCTL:-fittsctl}
"$FITTSCTL" sweep "$SWEEP" --out "$OUT" --shard 0/1 --json
"$FITTSCTL" fit "$OUT" --out "$OUT/fit.json" --csv "$OUT/fit-trials.csv"
