# Shared by bench/decode.sh and bench/serve/latency.sh (sourced, not run):
#   torch_setup   creates the venv TORCH_VENV (default target/torch-venv) if missing and installs
#                 bench/requirements-torch.txt into it (a no-op, and offline, once installed);
#                 sets torch_py to its interpreter.
# Environment: PYTHON (interpreter for the venv, default python3.11), TORCH_VENV.
torch_setup() {
    local root target venv
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    target="${CARGO_TARGET_DIR:-$root/target}"
    case "$target" in /*) ;; *) target="$root/$target" ;; esac
    venv="${TORCH_VENV:-$target/torch-venv}"
    if [ ! -x "$venv/bin/python" ]; then
        echo "== creating $venv (PyTorch from PyPI: the CUDA build, ~4.5 GB, a few minutes)" >&2
        "${PYTHON:-python3.11}" -m venv "$venv"
    fi
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
        -r "$root/bench/requirements-torch.txt"
    torch_py="$venv/bin/python"
}
