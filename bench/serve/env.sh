# Shared by bench/serve/interop.sh and bench/serve/latency.sh (sourced, not run):
#   serve_setup          builds the trainer (release) and the pinned venv target/serve-venv
#   serve_head OUT [--per-slot] [--layout L] ARGS  writes a features file and fits a head on it
#                        (ARGS go to `trainer fit`)
#   serve_start HEAD ARGS  starts `trainer serve HEAD --port 0 ARGS` and waits for its
#                        `serving ... on ws://HOST:PORT` line; sets SERVE_PID and SERVE_PORT
#   serve_stop           SIGTERM to that server; fails unless it exits 0
#   wait_listening PID LOG WHAT  waits for a server's `serving ... on ws://HOST:PORT` line
# Environment: PYTHON (interpreter for the venv, default python3.11), SERVE_VENV (default
# target/serve-venv), CARGO_TARGET_DIR as usual.

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
case "$target" in /*) ;; *) target="$root/$target" ;; esac
work="$target/serve"
venv="${SERVE_VENV:-$target/serve-venv}"
trainer="$target/release/trainer"
py="$venv/bin/python"
SERVE_PID=""
SERVE_PORT=""

serve_setup() {
    mkdir -p "$work"
    echo "== building the trainer (release)" >&2
    (cd "$root" && cargo build --release --quiet -p actionmap-cli --bin trainer)
    # shellcheck source=python/venv.sh
    source "$root/python/venv.sh"
    pinned_venv "$venv" "$root/bench/serve/requirements.txt" >&2
}

# serve_head OUT.amap [--per-slot] [--layout LAYOUT] [trainer fit flags...]
serve_head() {
    local out="$1" shape=()
    shift
    if [ "${1:-}" = "--per-slot" ]; then
        shape=(--per-slot)
        shift
    fi
    if [ "${1:-}" = "--layout" ]; then
        shape+=(--layout "$2")
        shift 2
    fi
    local features="${out%.amap}.features.safetensors"
    "$py" "$root/bench/serve/make_features.py" "$features" ${shape[@]+"${shape[@]}"}
    "$trainer" fit "$features" -o "$out" --quiet --eval-every 0 --checkpoint-every 0 "$@" >/dev/null
}

# wait_listening PID LOG WHAT: waits until LOG has the `serving ... on ws://HOST:PORT` line of
# process PID (sets LISTEN_PORT); fails if PID exits first or after 60 s.
wait_listening() {
    local pid="$1" log="$2" what="$3"
    for _ in $(seq 600); do
        LISTEN_PORT="$(sed -n 's/^serving .* on ws:\/\/.*:\([0-9][0-9]*\)$/\1/p' "$log")"
        [ -n "$LISTEN_PORT" ] && return 0
        if ! kill -0 "$pid" 2>/dev/null; then
            echo "$what exited before listening:" >&2
            cat "$log" >&2
            return 1
        fi
        sleep 0.1
    done
    echo "$what did not report listening within 60 s" >&2
    return 1
}

serve_start() {
    local head="$1" log
    shift
    log="$work/$(basename "$head" .amap).serve.log"
    # Created first: the server opens it only once it runs, and the poll below may come sooner.
    : >"$log"
    "$trainer" serve "$head" --port 0 "$@" 2>"$log" &
    SERVE_PID=$!
    wait_listening "$SERVE_PID" "$log" "server for $head"
    SERVE_PORT="$LISTEN_PORT"
}

serve_stop() {
    [ -n "$SERVE_PID" ] || return 0
    local rc=0
    kill -TERM "$SERVE_PID" 2>/dev/null || true
    wait "$SERVE_PID" || rc=$?
    SERVE_PID=""
    if [ "$rc" -ne 0 ]; then
        echo "server exited with status $rc after SIGTERM (expected 0)" >&2
        return 1
    fi
}

# Never leave a server behind, whatever fails.
trap 'if [ -n "$SERVE_PID" ]; then kill -TERM "$SERVE_PID" 2>/dev/null || true; fi' EXIT
