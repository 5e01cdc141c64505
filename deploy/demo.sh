#!/usr/bin/env bash
# reach demo: the plant and the controller as two background daemons over iceoryx2.
#
#   deploy/demo.sh [SCENARIO] [MODEL]
#
# Builds the release binaries if needed, starts the controller, then the plant, on SCENARIO
# (default scenarios/fig3.toml) with MODEL (default models/default.safetensors; without it the
# teacher law is used, and the script says so), waits for the plant to finish, stops the
# controller with SIGTERM, prints both summaries and checks that /dev/shm is clean.
#
# Environment: RUN_DIR (default out/demo-<time>), PREFIX (iceoryx2 service prefix, default
# reach-demo), WAIT (event|spin|hybrid, default hybrid), RT_FLAGS (e.g. "--fifo 80 --mlock"),
# PRECISION (f64|f32, the network's forward pass, default f64; docs/bench.md),
# PLANT_CPU / CONTROLLER_CPU (default 1 / 0 when the machine has two CPUs or more).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

case "${1:-}" in
    -h|--help)
        sed -n '2,13p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
esac

SCENARIO="${1:-scenarios/fig3.toml}"
MODEL="${2:-models/default.safetensors}"
PREFIX="${PREFIX:-reach-demo}"
WAIT="${WAIT:-hybrid}"
RT_FLAGS="${RT_FLAGS:-}"
PRECISION="${PRECISION:-f64}"
RUN_DIR="${RUN_DIR:-out/demo-$(date +%Y%m%d-%H%M%S)}"
BIN="$ROOT/target/release"

die() { echo "demo: $*" >&2; exit 1; }

[ -f "$SCENARIO" ] || die "scenario $SCENARIO not found"

if [ ! -x "$BIN/reach-plant" ] || [ ! -x "$BIN/reach-controller" ] \
    || [ -n "$(find plant/src controller/src shared/src shared/ipc/src -newer "$BIN/reach-plant" -name '*.rs' -print -quit)" ]; then
    echo "demo: building release binaries ..."
    cargo build --release -q -p reach-plant -p reach-controller
fi

if [ -f "$MODEL" ]; then
    CTRL_ARGS=(--controller rbf --model "$MODEL" --precision "$PRECISION")
    echo "demo: controller rbf, model $MODEL, precision $PRECISION"
else
    CTRL_ARGS=(--controller teacher)
    echo "demo: model $MODEL does not exist (train one first); using --controller teacher instead"
fi

NCPU="$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 1)"
PIN_PLANT=()
PIN_CTRL=()
if [ "$NCPU" -ge 2 ]; then
    PIN_PLANT=(--cpu "${PLANT_CPU:-1}")
    PIN_CTRL=(--cpu "${CONTROLLER_CPU:-0}")
fi

mkdir -p "$RUN_DIR"
RUN_DIR="$(cd "$RUN_DIR" && pwd)"
echo "demo: run directory $RUN_DIR"

CTRL_PID=""
PLANT_PID=""
cleanup() {
    # Only our own daemons, by pid.
    for pid in $PLANT_PID $CTRL_PID; do
        if kill -0 "$pid" 2>/dev/null; then kill -TERM "$pid" 2>/dev/null || true; fi
    done
}
trap cleanup EXIT INT TERM

# shellcheck disable=SC2086
setsid nohup "$BIN/reach-controller" run "${CTRL_ARGS[@]}" \
    --service-prefix "$PREFIX" --iox-config deploy/iceoryx2.toml --wait "$WAIT" \
    "${PIN_CTRL[@]}" $RT_FLAGS --summary "$RUN_DIR/controller.json" \
    </dev/null >"$RUN_DIR/controller.log" 2>&1 &
CTRL_PID=$!
echo "$CTRL_PID" >"$RUN_DIR/controller.pid"
echo "demo: controller started (pid $CTRL_PID, log $RUN_DIR/controller.log)"

# shellcheck disable=SC2086
setsid nohup "$BIN/reach-plant" --scenario "$SCENARIO" \
    --log "$RUN_DIR/plant.csv" --summary "$RUN_DIR/plant.json" \
    --service-prefix "$PREFIX" --iox-config deploy/iceoryx2.toml --wait "$WAIT" \
    --wait-for-controller 30 "${PIN_PLANT[@]}" $RT_FLAGS \
    </dev/null >"$RUN_DIR/plant.log" 2>&1 &
PLANT_PID=$!
echo "$PLANT_PID" >"$RUN_DIR/plant.pid"
echo "demo: plant started (pid $PLANT_PID, log $RUN_DIR/plant.log); running $SCENARIO ..."

# The plant is a child of this shell (setsid only detaches it from the terminal's session).
set +e
wait "$PLANT_PID"
PLANT_RC=$?
set -e
PLANT_PID=""
echo "demo: plant exited with status $PLANT_RC"

if kill -0 "$CTRL_PID" 2>/dev/null; then
    kill -TERM "$CTRL_PID"
fi
set +e
wait "$CTRL_PID"
CTRL_RC=$?
set -e
CTRL_PID=""
echo "demo: controller exited with status $CTRL_RC"

echo
echo "=== plant ==="
grep -E "summary|round trip|move [0-9]+:|real-time setup|safe hold|dropped" "$RUN_DIR/plant.log" \
    | sed -e 's/\x1b\[[0-9;]*m//g' || true
echo
echo "=== controller ==="
grep -E "summary|uplink|real-time setup" "$RUN_DIR/controller.log" \
    | sed -e 's/\x1b\[[0-9;]*m//g' || true
echo
echo "summaries: $RUN_DIR/plant.json $RUN_DIR/controller.json; trajectory: $RUN_DIR/plant.csv"

LEFT="$(find /dev/shm -maxdepth 1 -name "iox2_${PREFIX}_*" -print 2>/dev/null || true)"
if [ -n "$LEFT" ]; then
    echo "demo: NOT clean, left in /dev/shm:" >&2
    echo "$LEFT" >&2
    exit 1
fi
echo "demo: /dev/shm is clean (no iox2_${PREFIX}_* left)"
[ "$PLANT_RC" -eq 0 ] && [ "$CTRL_RC" -eq 0 ] || exit 1
