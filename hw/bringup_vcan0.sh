#!/usr/bin/env bash
# Create and bring up a virtual SocketCAN interface (vcan) for tests and the virtual plant.
#
# Idempotent: an existing interface is left as it is and only set up, so the script can run
# before every test session.
set -euo pipefail

usage() {
    cat <<USAGE
usage: $(basename "$0") [IFACE]
  IFACE  vcan interface to create (default vcan0)
Needs root (re-runs itself with sudo when not root).
USAGE
}

case "${1:-}" in
    -h|--help) usage; exit 0 ;;
esac
if [ "$#" -gt 1 ]; then
    usage >&2
    exit 2
fi
iface="${1:-vcan0}"

if [ "$(id -u)" -ne 0 ]; then
    exec sudo -- "$0" "$@"
fi

if ! ip link show "$iface" >/dev/null 2>&1; then
    # modprobe fails where vcan is built into the kernel; `ip link add` then still works.
    modprobe vcan 2>/dev/null || true
    ip link add dev "$iface" type vcan
fi
ip link set up "$iface"
ip -details link show "$iface"
