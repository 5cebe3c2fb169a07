# Shared by bench/decode.sh and bench/serve/latency.sh (sourced, not run):
#   torch_setup   makes the venv TORCH_VENV (default target/torch-venv) from
#                 bench/requirements-torch.txt with python/venv.sh's pinned_venv (a no-op, and
#                 offline, once installed); sets torch_py to its interpreter.
# Environment: PYTHON (interpreter for the venv, default python3.11), TORCH_VENV.
torch_setup() {
    local root target venv
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    target="${CARGO_TARGET_DIR:-$root/target}"
    case "$target" in /*) ;; *) target="$root/$target" ;; esac
    venv="${TORCH_VENV:-$target/torch-venv}"
    # shellcheck source=python/venv.sh
    source "$root/python/venv.sh"
    pinned_venv "$venv" "$root/bench/requirements-torch.txt" >&2
    torch_py="$venv/bin/python"
}
