"""Mutation testing of the two safety modules (make safety): every mutant killed, or explained here.

Usage: python tests/safety_mutation.py [checker|safety ...]

mutmut 3 mutates a copy of the package, so this script runs it in a scratch copy of the repository
(git ls-files) with the `[tool.mutmut]` section for one module at a time, then prints killed and
surviving mutants. A survivor is accepted only if its mutation is in EQUIVALENT below with the reason
it cannot change behaviour; anything else fails the run (exit 1). About 1 min (checker) and
10-15 min (safety) on 2 cores: too slow for CI, which runs the coverage gate instead.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MUTMUT = Path(sys.executable).parent / "mutmut"

MODULES = {
    "checker": ("gateway/checker.py", ["tests/test_checker.py"]),
    "safety": ("gateway/safety.py", ["tests/test_safety.py", "tests/test_safety_extra.py"]),
}

# (module, the mutated line as mutmut shows it after "+", stripped) -> why it is equivalent
EQUIVALENT: dict[tuple[str, str], str] = {
    # u1 is a whole number of quantisation steps (or within ulps of one); the thresholds sit at half
    # a step, or at bound + one step + 1e-9 rad: no frame value lands exactly on them, so > and >=
    # (< and <=) decide alike for every frame there is.
    ("checker", "if passthrough and abs(u1) >= 0.5 * tol:"): "threshold between representable values",
    ("checker", "if now < self._latched_until and abs(u1) >= 0.5 * tol:"): "threshold between representable values",
    ("checker", "if not (abs(u1) < lim.max_correction_rad + tol):    # also refuses NaN"): "threshold between representable values",
    ("checker", "if abs(u) >= max(lim.max_command_rad, abs(u2)) + tol:"): "threshold between representable values",
    # cantools tests `if decode_choices:` / `if scaling:`: None behaves as False
    ("checker", "values = message.decode(bytes(data), decode_choices=None, scaling=False)"): "None is falsy in cantools",
    ("checker", "values = message.decode(bytes(data), decode_choices=False, scaling=None)"): "None is falsy in cantools",
    # typing.cast does nothing at run time
    ("checker", "return cast(None, values)"): "cast is a no-op at run time",
    # --- gateway/safety.py (owned by core; survivors reviewed by reliability)
    # the lengths are compared just before: zip never sees unequal inputs
    ("safety", "for lo, hi in zip(input_min, input_max, strict=None):"): "lengths checked before",
    ("safety", "for lo, hi in zip(input_min, input_max, ):"): "lengths checked before",
    ("safety", "for lo, hi in zip(input_min, input_max, strict=False):"): "lengths checked before",
    # a longer prediction ring: every slot is still written before it is read
    ("safety", "slots = self.delay_cycles + 3"): "a larger ring holds the same predictions",
    # __init__ ends with reset(), which overwrites these
    ("safety", "self._pred_u1 = [1.0] * slots         # u1 applied at that cycle"): "overwritten by reset()",
    ("safety", "self._r2 = [1.0] * window"): "overwritten by reset()",
    ("safety", "self._y2 = [1.0] * window"): "overwritten by reset()",
    # a slot's ê and u1 are read only when its time matched, and record() writes all three at once
    ("safety", "self._pred_e[i] = None"): "read only after record() rewrote it",
    ("safety", "self._pred_u1[i] = None"): "read only after record() rewrote it",
    ("safety", "self._pred_u1[i] = 1.0"): "read only after record() rewrote it",
    # where the ring starts: the RMS uses the sample count, and the wrap re-sums every slot
    ("safety", "self._next = 1"): "ring start position does not enter the RMS",
    # `high` is only ever read for truth; None and False decide alike
    ("safety", "self.high = None"): "read only for truth",
    # 1e-9 of a period: the cap to one period moves elapsed by at most 5e-11 s, a step by ~1e-10 rad
    ("safety", "self._period_floor = period_s / (1.0 - _TIME_ROUNDING)"): "changes a step by < 1e-9 relative",
    ("safety", "self._period_floor = period_s * (1.0 + _TIME_ROUNDING)"): "changes a step by < 1e-9 relative",
    ("safety", "elif elapsed >= self._period_floor:      # one period (within float rounding of k·T) or more"):
        "at equality elapsed is within 1e-9 of a period either way",
    # elapsed == 0 gives a zero step on both paths
    ("safety", "if not elapsed >= 0.0:                   # same time, time went backwards, or NaN: no step"):
        "elapsed 0 gives step 0 either way",
    # inside these branches the value is strictly past a bound, never equal to the compared value
    ("safety", "u1 = bound if u1 >= 0 else -bound"): "u1 is past ±bound here, never 0",
    ("safety", "u1 = high if u1 >= high else low     # between u1 and u1_prev, so still within ±bound"):
        "u1 is outside [low, high] here, never equal to high",
    ("safety", "u = magnitude if u >= 0 else -magnitude"): "u is past ±magnitude here, never 0",
}


# The scratch copy is laid out as the wheel installs it (pyproject.toml package-dir): mutmut mutates
# files by path and the tests import dbw_gateway, which must then be the scratch copy's folder (it comes
# first on sys.path), not the checkout's editable install.
PACKAGE_FOLDERS = {"gateway/": "dbw_gateway/", "tools/": "dbw_gateway/tools/"}
DATA_FOLDERS = ("config/", "dbc/", "models/")


def scratch_name(name: str) -> str:
    """Where a repository file sits in the scratch copy."""
    for folder, package in PACKAGE_FOLDERS.items():
        if name.startswith(folder):
            return package + name[len(folder):]
    return name


def scratch_paths(tmp: Path, name: str) -> list[Path]:
    """The scratch copies of a repository file: data folders both at the top (tests read them there)
    and inside the package (dbw_gateway.data.*, where importlib.resources finds them)."""
    paths = [tmp / scratch_name(name)]
    if name.startswith(DATA_FOLDERS):
        paths.append(tmp / "dbw_gateway" / "data" / name)
    return paths


def run(module: str) -> tuple[int, list[tuple[str, str]]]:
    path, tests = MODULES[module]
    with tempfile.TemporaryDirectory(prefix=f"mut-{module}-") as tmp:
        files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
        for name in files.splitlines():
            src = REPO / name
            if src.is_file():
                for dst in scratch_paths(Path(tmp), name):
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(src, dst)
        with open(Path(tmp) / "pyproject.toml", "a") as f:
            f.write(f'\n[tool.mutmut]\npaths_to_mutate = ["{scratch_name(path)}"]\ntests_dir = {tests!r}\n'
                    'also_copy = ["dbc", "tests", "dbw_gateway", "models", "config"]\n'
                    'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]\n'.replace("'", '"'))
        subprocess.run([str(MUTMUT), "run", "--max-children", "2"], cwd=tmp, capture_output=True, text=True)
        results = subprocess.run([str(MUTMUT), "results", "--all", "true"], cwd=tmp, capture_output=True,
                                 text=True).stdout
        killed = len(re.findall(r": killed", results))
        survivors = []
        for name in re.findall(r"^\s*(\S+): survived", results, flags=re.M):
            diff = subprocess.run([str(MUTMUT), "show", name], cwd=tmp, capture_output=True, text=True).stdout
            plus = [line[1:].strip() for line in diff.splitlines() if line.startswith("+") and not line.startswith("+++")]
            survivors.append((name, plus[0] if plus else "?"))
        return killed, survivors


def main(argv: list[str]) -> int:
    failed = 0
    for module in argv or list(MODULES):
        killed, survivors = run(module)
        explained = [(n, line) for n, line in survivors if (module, line) in EQUIVALENT]
        unexplained = [(n, line) for n, line in survivors if (module, line) not in EQUIVALENT]
        print(f"{module}: {killed} killed, {len(survivors)} survived ({len(explained)} explained as equivalent)")
        for name, line in explained:
            print(f"  equivalent  {name}: {line}  -- {EQUIVALENT[(module, line)]}")
        for name, line in unexplained:
            print(f"  SURVIVED    {name}: {line}")
        failed += len(unexplained)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
