"""How long the slowest config files at the input caps take to read (issue 14: under 1 s).

Usage: python tests/bench/bench_config_input.py   (prints one line per file: size, best and worst of 5)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from dbw_gateway.config_input import MAX_CONFIG_BYTES, MAX_NODES, read_yaml  # noqa: E402
from tests.test_config_input import max_size_bodies  # noqa: E402


def main() -> int:
    print(f"caps: {MAX_CONFIG_BYTES} bytes, {MAX_NODES} values")
    with tempfile.TemporaryDirectory() as tmp:
        for name, body in max_size_bodies():
            path = Path(tmp) / f"{name}.yaml"
            path.write_text(body)
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                read_yaml(path)
                times.append(time.perf_counter() - t0)
            print(f"{name:12s} {path.stat().st_size:7d} B  best {min(times):.3f} s  worst {max(times):.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
