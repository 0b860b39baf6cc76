"""Start-up: from exec of `dbw-gateway run` to its READY=1 on the NOTIFY_SOCKET this script listens on.

Budget (issue 13): ≤ 1 s here. The shipped config on python-can virtual buses (nothing else to wait
for), the shipped model, Zenoh telemetry on a free loopback port: everything the daemon does before
READY=1 (imports, config and DBC, model check and session, buses, telemetry session, threads).
Floor: a bare interpreter that sends READY=1 at once (exec + Python start-up + one datagram), timed
the same way, alternating with the daemon. Also: the daemon's import time and which heavy packages
it imports (`python -X importtime`, one extra run).
Run: python tests/bench/bench_startup.py [--json PATH] [--quick]   (from the repository root)
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from tests.bench.bench_latency import shipped_config  # noqa: E402
from tests.bench.common import Results, arguments, load_line  # noqa: E402

BUDGET_S = 1.0
READY_TIMEOUT_S = 30.0
# Packages `dbw-gateway run` has no use for (simulator, learning, evaluation, tools, training stacks).
NOT_FOR_THE_DAEMON = ("dbw_gateway.sim", "dbw_gateway.learn", "dbw_gateway.evaluate", "dbw_gateway.tools", "torch", "sklearn",
                      "scipy", "matplotlib", "pandas", "dask", "asammdf", "onnx")
FLOOR_CODE = ("import os, socket\n"
              "s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)\n"
              "s.sendto(b'READY=1', os.environ['NOTIFY_SOCKET'])\n")


def daemon_command() -> list[str]:
    """The console script as installed (it imports `gateway` from PYTHONPATH = this tree)."""
    script = Path(sys.executable).with_name("dbw-gateway")
    return [str(script)] if script.exists() else [sys.executable, "-m", "dbw_gateway.cli"]


def time_to_ready(command: list[str], env: dict[str, str], tmp: Path, stderr=subprocess.DEVNULL) -> tuple[float, str]:
    """Seconds from just before exec to the READY=1 datagram; the process is then stopped (SIGTERM)."""
    sock_path = tempfile.mktemp(prefix="dbwready", dir="/tmp")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(READY_TIMEOUT_S)
    err_path = tmp / "stderr.txt"
    try:
        with open(err_path, "w") as err:
            t0 = time.perf_counter()
            proc = subprocess.Popen(command, env={**env, "NOTIFY_SOCKET": sock_path}, stdout=subprocess.DEVNULL,
                                    stderr=err if stderr is None else stderr, cwd=REPO)
            try:
                while True:
                    data = sock.recv(4096)
                    if b"READY=1" in data.split(b"\n"):
                        elapsed = time.perf_counter() - t0
                        break
            finally:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    finally:
        sock.close()
        os.unlink(sock_path)
    return elapsed, err_path.read_text() if stderr is None else ""


def heavy_imports(importtime: str) -> tuple[float, list[str]]:
    """Total import time (s) and the unneeded top-level packages from `-X importtime` output."""
    total_us, seen = 0, set()
    for line in importtime.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|(\s*)(\S+)", line)
        if not m:
            continue
        name = m.group(4)
        if len(m.group(3)) == 1:       # top level: its cumulative time counts once
            total_us += int(m.group(2))
        for banned in NOT_FOR_THE_DAEMON:
            # A package kept out on purpose (`sys.modules[name] = None`) still gets a line of a few µs
            # with no submodules: count a package only once something of it was really loaded.
            if name.startswith(banned + ".") or (name == banned and int(m.group(2)) >= 1000):
                seen.add(banned)
    return total_us / 1e6, sorted(seen)


def main() -> int:
    args = arguments(__doc__)
    runs = 3 if args.quick else 7
    results = Results("bench_startup")
    print(load_line())
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        config = shipped_config(tmp, {"planner": {"interface": "virtual", "channel": "startup-p"},
                                      "vehicle": {"interface": "virtual", "channel": "startup-v"}}, "startup")
        daemon = [*daemon_command(), "run", "--config", str(config)]
        floor = [sys.executable, "-c", FLOOR_CODE]
        time_to_ready(daemon, env, tmp)                       # warm-up: page cache, .pyc files
        gateway_s, floor_s = [], []
        for _ in range(runs):
            gateway_s.append(time_to_ready(daemon, env, tmp)[0])
            floor_s.append(time_to_ready(floor, env, tmp)[0])
        _, importtime = time_to_ready([sys.executable, "-X", "importtime", "-m", "dbw_gateway.cli", "run", "--config",
                                       str(config)], env, tmp, stderr=None)
    g, f = np.array(gateway_s), np.array(floor_s)
    import_s, heavy = heavy_imports(importtime)
    print(f"`{Path(daemon[0]).name} run` exec → READY=1: median {np.median(g):.3f} s (min {g.min():.3f}, "
          f"max {g.max():.3f}, n={runs})   budget ≤ {BUDGET_S:g} s")
    print(f"floor, bare interpreter exec → READY=1: median {np.median(f):.3f} s (min {f.min():.3f}, max {f.max():.3f})")
    print(f"imports of the daemon (-X importtime, one run): {import_s:.3f} s; packages it has no use for: "
          f"{', '.join(heavy) or 'none'}")
    results.add("startup.ready", "start-up: exec → READY=1 (median)", float(np.median(g)), "s", budget=BUDGET_S,
                floor="startup.floor")
    results.add("startup.floor", "floor: bare interpreter exec → READY=1 (median)", float(np.median(f)), "s", table=False)
    results.add("startup.imports", "start-up: import time of the daemon (-X importtime)", import_s, "s",
                note="not needed: " + (", ".join(heavy) or "none"))
    print(load_line())
    results.write(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
