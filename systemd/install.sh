#!/bin/sh
# Install dbw-gateway on the vehicle computer (run as root from the repository checkout):
#   sudo systemd/install.sh [PREFIX]      (PREFIX of the venv, default /opt/dbw-gateway)
# Creates the dedicated system user `dbw`, /etc/dbw-gateway (config, DBC, models; root-owned,
# group-readable by dbw), a venv with the runtime dependencies only, the dbw-gateway launcher in
# /usr/local/bin and the systemd unit. It does not start the service: edit the config, run
# `dbw-gateway check /etc/dbw-gateway/gateway.yaml`, then `systemctl enable --now dbw-gateway`.
set -eu

here=$(cd "$(dirname "$0")/.." && pwd)
prefix=${1:-/opt/dbw-gateway}
etc=/etc/dbw-gateway

if [ "$(id -u)" -ne 0 ]; then
    echo "install.sh: run as root" >&2
    exit 2
fi

# 1. The service user: no login, no home, a system uid.
if ! getent passwd dbw >/dev/null; then
    useradd --system --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin \
        --user-group --comment "dbw-gateway service" dbw
fi

# 2. The package in its own venv: runtime dependencies only (no training/simulation extras), with the
# control cycle compiled by mypyc (setup.py; built in a throwaway venv that has the compiler, so the
# runtime venv gets no build tools). Without a C compiler and the Python headers that build fails and
# the pure-Python package is installed instead: the same behaviour, about 2.5x the CPU per cycle.
python3 -m venv "$prefix"
"$prefix/bin/pip" install --upgrade pip >/dev/null
build=$(mktemp -d)
if python3 -m venv "$build/venv" && "$build/venv/bin/pip" install -q "setuptools>=77" "mypy>=1.8" \
        && DBW_GATEWAY_COMPILE=1 "$build/venv/bin/pip" wheel -q --no-build-isolation --no-deps \
            -w "$build/dist" "$here"; then
    "$prefix/bin/pip" install "$build"/dist/dbw_gateway-*.whl
else
    echo "install.sh: the compiled build failed (needs gcc and python3-dev): installing the pure-Python package" >&2
    "$prefix/bin/pip" install "$here"
fi
rm -rf "$build"
ln -sf "$prefix/bin/dbw-gateway" /usr/local/bin/dbw-gateway

# 3. Configuration: keep an existing config; the DBC and models live beside it.
install -d -m 0750 -o root -g dbw "$etc" "$etc/models"
install -m 0640 -o root -g dbw "$here/dbc/dbw_steering.dbc" "$etc/dbw_steering.dbc"
if [ ! -e "$etc/gateway.yaml" ]; then
    install -m 0640 -o root -g dbw "$here/config/vehicle-socketcan.yaml" "$etc/gateway.yaml"
fi
for model in "$here"/models/*.onnx; do
    [ -e "$model" ] && install -m 0640 -o root -g dbw "$model" "$etc/models/"
done

# 4. The unit.
install -m 0644 "$here/systemd/dbw-gateway.service" "$here/systemd/dbw-gateway-cangw.service" /etc/systemd/system/
install -d /usr/share/doc/dbw-gateway
install -m 0644 "$here/docs/deployment.md" /usr/share/doc/dbw-gateway/deployment.md
systemctl daemon-reload

echo "installed. next:"
echo "  edit $etc/gateway.yaml (buses, model path + sha256)"
echo "  dbw-gateway check $etc/gateway.yaml"
echo "  dbw-gateway cangw --config $etc/gateway.yaml --apply   # split bus with can-gw"
echo "  systemctl enable --now dbw-gateway; journalctl -u dbw-gateway -f"
