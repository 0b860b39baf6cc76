"""What every benchmark script shares: percentiles, the machine's load, and the figures it hands to
`run_all` (the `make bench` table and its JSON).

A script prints its own readable lines and, given `--json PATH`, also writes its figures there: each
with the budget it is held to (issue 13 / the control-path budgets) and the key of the floor it is
measured against (what the same work costs with nothing of ours in it: a bare relay, a bare
onnxruntime call). Budgets and floors live next to the measurement so the table cannot drift from
what was measured.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Figure:
    """One measured number, with the budget it must meet and the floor it is compared to."""

    key: str
    label: str
    value: float
    unit: str
    budget: float | None = None
    at_least: bool = False          # budget is a minimum (throughput, real-time factor), not a maximum
    floor: str | None = None        # key of the floor figure this one is compared to
    max_x_floor: float | None = None  # a budget relative to the floor (figure / floor at most this)
    table: bool = True              # a row of `make bench`'s table (else only in the JSON)
    note: str = ""


@dataclass
class Results:
    """The figures of one script, with the load around them."""

    script: str
    figures: list[Figure] = field(default_factory=list)
    load_before: tuple[float, float, float] = field(default_factory=os.getloadavg)
    load_after: tuple[float, float, float] | None = None

    def add(self, key: str, label: str, value: float, unit: str, **kwargs) -> Figure:
        figure = Figure(key, label, float(value), unit, **kwargs)
        self.figures.append(figure)
        return figure

    def write(self, path: str | None) -> None:
        self.load_after = os.getloadavg()
        if path:
            Path(path).write_text(json.dumps(asdict(self), indent=1))


def gateway_build() -> tuple[str, str]:
    """(name, key tag) of the dbw_gateway build this process imports: the compiled one (`make compiled`,
    on PYTHONPATH; what the car runs) or the pure-Python source. Figures of the two are told apart by
    the tag (".compiled" or "")."""
    from dbw_gateway import control_build

    build = control_build()
    return build, (".compiled" if build == "compiled" else "")


def child_pythonpath() -> str:
    """PYTHONPATH for a process this benchmark starts: the same build as ours (run_all puts the
    compiled build first on it), then the repository (tests.*, relay.py)."""
    inherited = os.environ.get("PYTHONPATH", "")
    return os.pathsep.join(p for p in (inherited, str(REPO)) if p)


def arguments(doc: str | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    parser.add_argument("--json", help="also write the figures to this file (run_all uses it)")
    parser.add_argument("--quick", action="store_true", help="fewer samples (a smoke run, not to quote)")
    return parser.parse_args()


def us(ns: np.ndarray | Iterable[float], scale: float = 1e-3) -> np.ndarray:
    """Samples in µs: from integer ns (scale 1e-3, the default) or from seconds (scale 1e6)."""
    return np.asarray(ns, dtype=np.float64) * scale


def pct(samples: np.ndarray, q: float) -> float:
    return float(np.percentile(samples, q))


def summary(samples_us: np.ndarray) -> str:
    return (f"p50 {pct(samples_us, 50):8.1f} µs  p99 {pct(samples_us, 99):8.1f} µs  "
            f"max {samples_us.max():9.1f} µs  (n={len(samples_us)})")


def load_line() -> str:
    one, five, fifteen = os.getloadavg()
    return f"cores {os.cpu_count()}, load average {one:.2f} {five:.2f} {fifteen:.2f}"


def _normal_priority() -> None:
    """In a child before exec: SCHED_OTHER at nice 0, whatever the parent runs with."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.setpriority(os.PRIO_PROCESS, 0, 0)


class CpuHogs:
    """`n` competing CPU-bound processes at normal priority (a pure-Python busy loop each), for as
    long as the `with` block runs: the 'under load' of the latency figures."""

    def __init__(self, n: int = 2):
        self.n = n
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> CpuHogs:
        code = "while True:\n    pass\n"
        self.procs = [subprocess.Popen([sys.executable, "-c", code], preexec_fn=_normal_priority)
                      for _ in range(self.n)]
        time.sleep(0.3)   # let them reach the run queue
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in self.procs:
            proc.kill()
        for proc in self.procs:
            proc.wait()
        self.procs = []
