"""Optional native build of the control cycle (mypyc); everything else is in pyproject.toml.

`DBW_GATEWAY_COMPILE=1 pip wheel --no-build-isolation --no-deps -w dist .` (or `make wheel`) compiles the
modules every planner command runs through with mypyc, mypy's compiler for type-annotated Python: the
same source, the same behaviour (tests/test_compiled.py drives one closed loop both ways and compares
every record), about 2.5x less CPU per cycle (docs/performance.md). The wheel is for the machine it was
built on (CPython version and CPU architecture): build it on, or for, the car. Without the variable the
package is pure Python, as `pip install -e .` for development always is (an in-place native build would
shadow edited sources with a stale compiled copy).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from setuptools import setup

# The control path: the loop's frame rules, the core and what it calls every command (decode, model
# step, compensator, schedule, supervisor, gate, online estimators, the output checker).
COMPILED_MODULES = ("loop", "checker", "core", "compensator", "schedule", "features", "online", "safety", "codec",
                    "adaptation", "guard", "predictor")


def _compiled_extensions() -> list:
    if os.environ.get("DBW_GATEWAY_COMPILE", "") != "1":
        return []
    from mypyc.build import mypycify

    # mypyc names a module after its path, and the import package dbw_gateway lives in gateway/
    # (package-dir): compile a copy laid out as the package (the wheel's .py files stay the sources).
    here = Path(__file__).resolve().parent
    staging = here / "build" / "mypyc-src"
    shutil.rmtree(staging, ignore_errors=True)
    package = staging / "dbw_gateway"
    package.mkdir(parents=True)
    for source in (here / "gateway").glob("*.py"):
        shutil.copy2(source, package / source.name)
    old = os.getcwd()
    os.chdir(staging)
    try:
        return mypycify(["--ignore-missing-imports", *(f"dbw_gateway/{name}.py" for name in COMPILED_MODULES)],
                        opt_level="3", target_dir=str(here / "build" / "mypyc-c"), group_name="dbw_gateway")
    finally:
        os.chdir(old)


setup(ext_modules=_compiled_extensions())
