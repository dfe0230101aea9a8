#!/usr/bin/env bash
# Makes the screenshots of docs/monitoring.md from a live lab session (`cdsp lab --realtime`):
# the terminal spy's channel table and message screen (tmux, captured with colours, rendered to
# PNG by AnsiPng.java) and lcm-spy as tools/spy starts it (under Xvfb; the test's Java agent
# opens the structure viewer of JOINT_STATE and takes the screenshot). Needs a release build;
# inside a network namespace, run it with `ip netns exec NS`.
#
#   docs/monitoring/screenshots.sh [PORT]
set -euo pipefail
source "$(dirname "$0")/../../tools/setup.sh"
ensure_apt
ensure_spy_jar
cd "$ROOT"
PORT="${1:-7880}"
URL="udpm://239.255.76.67:$PORT?ttl=0"
CDSP="$ROOT/target/release/cdsp"
DOCS="$ROOT/docs/monitoring"
TMP="$(mktemp -d)"
SOCK="cdsp-screenshots-$$"
trap 'tmux -L "$SOCK" kill-server 2>/dev/null || true; rm -rf "$TMP"' EXIT

# Long enough to outlast both captures; waited for at the end (killing `cdsp lab` would leave
# its live nodes running).
"$CDSP" lab --realtime --tasks wire-insertion --demos 3 --trials 12 --port "$PORT" --out "$TMP/lab" \
  >"$TMP/lab.out" 2>&1 &
LAB=$!
sleep 20 # the nodes are up and the demonstrations are being taught

tmux -L "$SOCK" -f /dev/null new-session -d -s spy -x 150 -y 40 "$CDSP spy --lcm-url '$URL'"
sleep 8
tmux -L "$SOCK" capture-pane -p -e -t spy >"$TMP/table.ansi"
# The joint states' last message, and its first joint angle plotted.
keys() { for k in "$@"; do tmux -L "$SOCK" send-keys -t spy "$k"; sleep 0.1; done; }
keys / J O I N T _ S Enter Enter
# Fields in name order: arm, clamped, effort[0..6], mode, name[0..6], num_joints, position[0].
for _ in $(seq 18); do keys Down; done
keys Enter
sleep 8
tmux -L "$SOCK" capture-pane -p -e -t spy >"$TMP/message.ansi"
java "$DOCS/AnsiPng.java" "$TMP/table.ansi" "$DOCS/tui-table.png"
java "$DOCS/AnsiPng.java" "$TMP/message.ansi" "$DOCS/tui-message.png"

mkdir -p "$TMP/probe/classes" "$TMP/out"
javac -d "$TMP/probe/classes" "$ROOT/tools/cli/tests/spy_support/SpyProbe.java"
printf 'Premain-Class: SpyProbe\n' >"$TMP/probe/manifest"
jar cfm "$TMP/probe/probe.jar" "$TMP/probe/manifest" -C "$TMP/probe/classes" .
JDK_JAVA_OPTIONS="-javaagent:$TMP/probe/probe.jar=delay=8,out=$TMP/out,open=JOINT_STATE" \
  xvfb-run -a -s "-screen 0 1500x640x24" "$ROOT/tools/spy" --lcm-url="$URL" | grep "LCM types"
cp "$TMP/out/screen.png" "$DOCS/lcm-spy.png"
wait "$LAB"
echo "wrote $DOCS/tui-table.png, $DOCS/tui-message.png, $DOCS/lcm-spy.png"
