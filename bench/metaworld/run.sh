#!/usr/bin/env bash
# The MetaWorld MT10 experiment, end to end: venv (pinned, target/metaworld-venv), trainer build,
# demonstrations, training, closed-loop evaluation through `trainer serve`, RESULTS.md + charts.
#
#   bash bench/metaworld/run.sh            # full run, both regimes (budget: 150 min each on
#                                          # 2 cores), writes bench/metaworld/RESULTS.md and *.png
#                                          # and each regime's results/REGIME.json.gz (--regimes X
#                                          # reruns one, the report keeps the other's record)
#   bash bench/metaworld/run.sh --quick    # CI smoke (3 tasks, few demos/steps/episodes, both
#                                          # regimes); outputs in target/metaworld/quick/, exit != 0
#                                          # on failure
#   bash bench/metaworld/run.sh --suite multimodal [--quick]
#                                          # the multimodal suite (multimodal.py: detours, the new
#                                          # decoders, then the same decoders on MT10), writes
#                                          # bench/metaworld/MULTIMODAL.md + trajectories.png
#
# Further arguments go to experiment.py (--regimes onehot,state, --fresh, --workers N,
# --set KEY=VALUE, --work DIR, --out DIR) or multimodal.py (--quick, --fresh, --workers N,
# --work DIR, --out DIR, --no-mt10).
set -euo pipefail
SUITE=mt10
if [[ ${1:-} == --suite ]]; then
    SUITE=${2:?--suite needs mt10 or multimodal}
    shift 2
fi
case $SUITE in
    mt10 | multimodal) ;;
    *) echo "error: --suite $SUITE: expected mt10 or multimodal" >&2; exit 2 ;;
esac
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
VENV=target/metaworld-venv
REQ=bench/metaworld/requirements.txt
if [[ -d ${HOME:-/root}/.cargo/bin ]]; then export PATH="${HOME:-/root}/.cargo/bin:$PATH"; fi

source python/venv.sh
pinned_venv "$VENV" "$REQ" >/dev/null
"$VENV/bin/python" -m pyflakes bench/metaworld/*.py

cargo build --release -q -p actionmap-cli --bin trainer
# One BLAS/OpenMP thread per process: the experiment runs two jobs on two cores.
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
if [[ $SUITE == multimodal ]]; then
    exec "$VENV/bin/python" bench/metaworld/multimodal.py suite "$@"
fi
exec "$VENV/bin/python" bench/metaworld/experiment.py "$@"
