# The Python package's venv, shared by .ci/run and bench/train.sh (sourced, not run):
#   python_venv      creates target/python-venv from python/requirements.txt (pinned: torch,
#                    transformers, lerobot, maturin), cached and rebuilt only when that file
#                    changes (a copy of it lives in the venv); sets PY_VENV.
#   python_package   builds and installs ./python into it (maturin, abi3 wheel in target/).
# torch from PyPI is the CUDA build, several GB: the cold install takes minutes.
# Environment: PYTHON (interpreter for the venv, default python3.11).
python_venv() {
    local root req
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    req=$root/python/requirements.txt
    PY_VENV=$root/target/python-venv
    if [[ ! -x $PY_VENV/bin/python ]] || ! cmp -s "$req" "$PY_VENV/requirements.txt"; then
        rm -rf "$PY_VENV"
        "${PYTHON:-python3.11}" -m venv "$PY_VENV"
        "$PY_VENV/bin/pip" install -q --disable-pip-version-check -r "$req"
        cp "$req" "$PY_VENV/requirements.txt"
    else
        echo "cached: $PY_VENV matches $req"
    fi
}

python_package() {
    local root
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    (cd "$root" && PATH="$PY_VENV/bin:$PATH" "$PY_VENV/bin/pip" install -q \
        --disable-pip-version-check --no-build-isolation --no-deps --force-reinstall ./python)
}
