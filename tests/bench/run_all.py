"""`make bench`: run every benchmark script here (bench_*.py), then print one table of every figure
beside its budget and its floor, and write the table as JSON.

Benchmarks measure speed and print; they are not tests and pytest does not collect them. A script
that takes `--json PATH` (tests/bench/common.py) contributes rows to the table; any other script's
output is printed as it is. The floor of a figure is what the same work costs with nothing of ours
in it (a bare relay, a bare onnxruntime call of a 1-node graph, a bare interpreter), measured in the
same run; "x floor" is the figure over it.
Usage: python -m tests.bench.run_all [--quick] [--out reports/bench.json] [name-substring ...]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
DEFAULT_OUT = REPO / "reports" / "bench.json"
# The compiled build (`make compiled`), timed beside the pure-Python one where it exists.
COMPILED = REPO / "build" / "compiled"
# The scripts whose figures depend on the build (the cycle, and the frame path through it).
TIMED_BOTH_BUILDS = ("bench_cycle", "bench_latency")
# The order of the table: the figures first.
ORDER = ("bench_cycle", "bench_latency", "bench_startup", "bench_loop", "bench_sim")


def takes_json(script: Path) -> bool:
    return "tests.bench.common import" in script.read_text()


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def fmt(value: float | None, unit: str = "") -> str:
    if value is None:
        return "-"
    text = f"{value:.2f}" if abs(value) < 10 else f"{value:.0f}" if abs(value) >= 100 else f"{value:.1f}"
    return f"{text} {unit}".strip()


def table(runs: list[dict]) -> list[dict]:
    rows = []
    for run in runs:
        by_key = {f["key"]: f for f in run["figures"]}
        for f in run["figures"]:
            floor = by_key.get(f["floor"]) if f["floor"] else None
            budget = f["budget"]
            x_floor = f["value"] / floor["value"] if floor and floor["value"] else None
            checks = []
            if budget is not None:
                checks.append(f["value"] >= budget if f["at_least"] else f["value"] <= budget)
            if f["max_x_floor"] is not None and x_floor is not None:
                checks.append(x_floor <= f["max_x_floor"])
            rows.append({**f, "script": run["script"], "floor_value": floor["value"] if floor else None,
                         "floor_label": floor["label"] if floor else None, "x_floor": x_floor,
                         "meets": all(checks) if checks else None, "load": run["load_before"]})
    return rows


def print_table(rows: list[dict]) -> None:
    print(f"\n{'figure':<62} {'measured':>16} {'budget':>16} {'floor':>16} {'x floor':>7}  ok")
    for r in rows:
        if not r["table"]:
            continue
        budgets = [] if r["budget"] is None else [("≥ " if r["at_least"] else "≤ ") + fmt(r["budget"], r["unit"])]
        if r["max_x_floor"] is not None:
            budgets.append(f"≤ {r['max_x_floor']:g}x floor")
        budget = ", ".join(budgets) or "-"
        ok = {None: "", True: "yes", False: "NO"}[r["meets"]]
        x = "-" if r["x_floor"] is None else f"{r['x_floor']:.2f}"
        print(f"{r['label'][:62]:<62} {fmt(r['value'], r['unit']):>16} {budget:>16} "
              f"{fmt(r['floor_value'], r['unit']):>16} {x:>7}  {ok}")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples (a smoke run, not to quote)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="JSON file for the table (default %(default)s)")
    parser.add_argument("names", nargs="*", help="only scripts whose name contains one of these")
    args = parser.parse_args(argv)
    scripts = sorted(HERE.glob("bench_*.py"),
                     key=lambda s: (ORDER.index(s.stem) if s.stem in ORDER else len(ORDER), s.name))
    if args.names:
        scripts = [s for s in scripts if any(a in s.name for a in args.names)]
    started = datetime.datetime.now(datetime.timezone.utc)
    load_start = os.getloadavg()
    runs, failed = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for script in scripts:
            print(f"== {script.name}", flush=True)
            command = [sys.executable, str(script)]
            out = Path(tmp) / f"{script.stem}.json"
            if takes_json(script):
                command += ["--json", str(out)] + (["--quick"] if args.quick else [])
            builds = [("", str(REPO))]
            if script.stem in TIMED_BOTH_BUILDS and COMPILED.is_dir():   # `make compiled`: what the car runs
                builds.append(("compiled", f"{COMPILED}{os.pathsep}{REPO}"))
            for build, path in builds:
                result = out.with_name(f"{script.stem}{build}.json")
                if result != out and "--json" in command:
                    command = [result.as_posix() if c == str(out) else c for c in command]
                rc = subprocess.call(command, cwd=REPO, env={**os.environ, "PYTHONPATH": path})
                if rc:
                    print(f"!! {script.name} {build} exited {rc}")
                    failed.append(script.name)
                elif result.exists():
                    runs.append(json.loads(result.read_text()))
    rows = table(runs)
    print_table(rows)
    missed = [r["key"] for r in rows if r["meets"] is False]
    load_end = os.getloadavg()
    print(f"\n{len(rows)} figures, {sum(r['meets'] is True for r in rows)} within budget, {len(missed)} not"
          f"{': ' + ', '.join(missed) if missed else ''}; load average {load_start[0]:.2f} at the start, "
          f"{load_end[0]:.2f} at the end ({os.cpu_count()} cores)")
    report = {"started_utc": started.isoformat(timespec="seconds"), "commit": git_commit(),
              "quick": args.quick, "cores": os.cpu_count(), "load_start": load_start, "load_end": load_end,
              "python": sys.version.split()[0], "failed": failed, "figures": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1, ensure_ascii=False) + "\n")
    print(f"table written to {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
