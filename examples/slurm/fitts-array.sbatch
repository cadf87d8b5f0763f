#!/bin/bash
# The Fitts sweep as a SLURM job array: array task I of N runs the trials with index % N == I
# (fittsctl reads SLURM_ARRAY_TASK_ID/COUNT/MIN) on SLURM_CPUS_PER_TASK worker processes, into the
# same sweep folder. Shards never share a file, and a preempted or killed task loses only the trials
# it was running: re-submitting runs just what is missing. Submit with submit.sh, which adds the
# dependent fit job. Variables: SWEEP (sweep file), OUT (sweep folder), FITTSCTL (the command).
#SBATCH --job-name=fitts-sweep
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
#SBATCH --time=01:00:00
#SBATCH --output=fitts-sweep-%A_%a.out
set -euo pipefail
SWEEP=${SWEEP:-configs/fitts.yaml}
OUT=${OUT:-runs/fitts}
FITTSCTL=${FITTSCTL:-fittsctl}
# exit code 3 (some trial failed) marks the array task FAILED; the failure is recorded in its run folder
"$FITTSCTL" sweep "$SWEEP" --out "$OUT" --json
