#!/usr/bin/env bash
# Bring up a real SocketCAN interface for the tsic_ros drive bus (classical CAN).
#
# The bitrate can only be changed while the link is down, so the link is taken down first;
# restart-ms makes the kernel leave bus-off by itself instead of staying silent until a
# manual restart (the controller then sees missed cycles, not a dead interface).
set -euo pipefail

usage() {
    cat <<USAGE
usage: $(basename "$0") [BITRATE] [IFACE] [RESTART_MS]
  BITRATE     nominal bitrate in bit/s (default 1000000)
  IFACE       SocketCAN interface (default can0)
  RESTART_MS  automatic restart delay after bus-off, ms (default 100)
Needs root (re-runs itself with sudo when not root).
USAGE
}

case "${1:-}" in
    -h|--help) usage; exit 0 ;;
esac
if [ "$#" -gt 3 ]; then
    usage >&2
    exit 2
fi

bitrate="${1:-1000000}"
iface="${2:-can0}"
restart_ms="${3:-100}"
for number in "$bitrate" "$restart_ms"; do
    case "$number" in
        ''|*[!0-9]*) echo "error: '$number' is not a positive integer" >&2; usage >&2; exit 2 ;;
    esac
done

if [ "$(id -u)" -ne 0 ]; then
    exec sudo -- "$0" "$@"
fi

if ! ip link show "$iface" >/dev/null 2>&1; then
    echo "error: no interface '$iface' (is the CAN adapter plugged in and its driver loaded?)" >&2
    exit 1
fi

ip link set "$iface" down
ip link set "$iface" type can bitrate "$bitrate" restart-ms "$restart_ms"
ip link set "$iface" up
ip -details link show "$iface"
