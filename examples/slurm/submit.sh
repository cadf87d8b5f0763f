#!/bin/bash
# Submit the sweep array and the dependent fit job. Extra arguments go to the array's sbatch
# (e.g. --array=0-15 --partition=short). Run from the repository (or set SWEEP, OUT and FITTSCTL).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
array_job=$(sbatch --parsable "$@" "$here/fitts-array.sbatch")
fit_job=$(sbatch --parsable --dependency="afterany:${array_job}" "$here/fitts-fit.sbatch")
echo "sweep array job ${array_job}; fit job ${fit_job} runs when it ends"
