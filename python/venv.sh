# Pinned venvs (sourced, not run): the one home of every venv the checks and benchmarks make
# (.ci/run, bench/train.sh, bench/decode.sh, bench/torch_env.sh, bench/serve/env.sh and
# bench/metaworld/run.sh).
#   pinned_venv DIR REQ   creates the venv DIR from the requirements file REQ, cached and rebuilt
#                    only when REQ changes (a copy of it lives in a venv it made; a venv it did
#                    not make is installed into, never removed).
#   python_venv      the Python package's: target/python-venv from python/requirements.txt
#                    (pinned: torch, transformers, lerobot, maturin); sets PY_VENV.
#   python_package   builds and installs ./python into it (maturin, abi3 wheel in target/).
# torch from PyPI is the CUDA build, about 8.5 GB installed: the cold install takes minutes.
# Environment: PYTHON (interpreter for the venv, default python3.11).
pinned_venv() {
    local dir=$1 req=$2 pin made=
    if [[ -x $dir/bin/python ]] && cmp -s "$req" "$dir/requirements.txt"; then
        echo "cached: $dir matches $req"
        return
    fi
    # A venv made here (it holds the copy) is rebuilt from scratch when its pins change; any
    # other one, such as a user's own passed as TORCH_VENV, is installed into on every call
    # (offline once the pins are there) and never removed.
    if [[ -f $dir/requirements.txt ]]; then rm -rf "$dir"; fi
    if [[ ! -x $dir/bin/python ]]; then
        "${PYTHON:-python3.11}" -m venv "$dir"
        made=1
    fi
    # Each requirements file pins its whole resolved set, so --no-deps installs exactly it.
    # No cache, and the CUDA build's big wheels (torch, nvidia-*: 4 GB) one pip call each:
    # otherwise all of them sit on disk twice, in the cache and in pip's temp folder, beside
    # the 8.5 GB they unpack to, and a CI disk with 11 GB free runs out.
    for pin in $(grep -E '^(torch|nvidia-[a-z0-9-]+)==' "$req"); do
        "$dir/bin/pip" install -q --disable-pip-version-check --no-cache-dir --no-deps "$pin"
    done
    "$dir/bin/pip" install -q --disable-pip-version-check --no-cache-dir --no-deps -r "$req"
    if [[ -n $made ]]; then cp "$req" "$dir/requirements.txt"; fi
}

python_venv() {
    local root
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    PY_VENV=$root/target/python-venv
    pinned_venv "$PY_VENV" "$root/python/requirements.txt"
}

python_package() {
    local root
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    (cd "$root" && PATH="$PY_VENV/bin:$PATH" "$PY_VENV/bin/pip" install -q \
        --disable-pip-version-check --no-build-isolation --no-deps --force-reinstall ./python)
}
