"""The installable package: the wheel is built, installed into a fresh venv and run from an empty folder.

Why: `pip install .` once gave a wheel without the config, DBC and model, and with two generic
top-level packages (`gateway`, `tools`). Here the wheel is built from the repository's own files (no
copy is committed), installed without the checkout anywhere on sys.path, and `dbw-gateway` must find
its embedded defaults inside the installed package. To stay offline and fast, the temporary venv reads
the third-party dependencies from this interpreter's site-packages through a .pth path line; the
dbw_gateway it imports must be the one installed in the temporary venv (asserted).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from dbw_gateway import resources

REPO = Path(__file__).resolve().parents[1]
# What the wheel is built from: the build configuration and the folders pyproject.toml maps.
BUILD_INPUTS = ("pyproject.toml", "setup.py", "README.md", "gateway", "tools", "config", "dbc", "models")
# repository folder -> where its files land in the wheel (pyproject.toml package-dir)
DATA_FOLDERS = {"config": "dbw_gateway/data/config", "dbc": "dbw_gateway/data/dbc",
                "models": "dbw_gateway/data/models"}
DATA_SUFFIXES = (".yaml", ".dbc", ".onnx")


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def test_every_package_folder_is_listed_in_pyproject() -> None:
    tomllib = pytest.importorskip("tomllib" if sys.version_info >= (3, 11) else "tomli")
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setuptools["packages"])
    mapped = setuptools["package-dir"]
    folders = {"dbw_gateway": REPO / "gateway", "dbw_gateway.tools": REPO / "tools"}
    want = set()
    for name, root in folders.items():
        assert (REPO / mapped[name]).resolve() == root
        for init in root.rglob("__init__.py"):
            rel = init.parent.relative_to(root).parts
            want.add(".".join((name, *rel)))
    assert want - listed == set(), "package folders missing from [tool.setuptools] packages"


def test_the_embedded_defaults_are_the_repository_files() -> None:
    # In a checkout (editable install) the data packages are the repository's own folders.
    assert resources.DEFAULT_CONFIG == REPO / "config" / "gateway.yaml"
    assert resources.DEFAULT_DBC == REPO / "dbc" / "dbw_steering.dbc"


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, Path]:
    """The wheel built from the repository, installed (not editable) into a new venv."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    for name in BUILD_INPUTS:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(path, src / name)
    dist = base / "dist"
    # --no-build-isolation: build with this interpreter's setuptools (offline, seconds).
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                            "--no-index", "-q", "-w", str(dist), str(src)], capture_output=True, text=True,
                           env=_clean_env(), timeout=300)
    assert build.returncode == 0, build.stderr
    (wheel,) = dist.glob("dbw_gateway-*.whl")
    env_dir = base / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                              "--no-index", "-q", str(wheel)], capture_output=True, text=True,
                             env=_clean_env(), timeout=300)
    assert install.returncode == 0, install.stderr
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    # The third-party dependencies from this interpreter's site-packages (after the venv's own):
    # a path line only, so .pth files there (this checkout's editable finder) are not run.
    deps = [p for p in sys.path if p.endswith(("site-packages", "dist-packages")) and Path(p).is_dir()]
    (Path(purelib) / "zz_test_deps.pth").write_text("\n".join(deps) + "\n")
    cwd = base / "elsewhere"
    cwd.mkdir()
    return {"wheel": wheel, "venv": env_dir, "python": py, "script": env_dir / "bin" / "dbw-gateway",
            "purelib": Path(purelib), "cwd": cwd}


def run_in(installed: dict[str, Path], *argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(a) for a in argv], cwd=installed["cwd"], capture_output=True, text=True,
                          env=_clean_env(), timeout=timeout)


def test_the_wheel_holds_one_import_package_and_the_repository_data(installed) -> None:
    with zipfile.ZipFile(installed["wheel"]) as wheel:
        names = wheel.namelist()
        tops = {n.split("/")[0] for n in names}
        assert {t for t in tops if not t.endswith(".dist-info")} == {"dbw_gateway"}
        top_level = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
        assert wheel.read(top_level).decode().split() == ["dbw_gateway"]
        assert "dbw_gateway/tools/echo.py" in names and "dbw_gateway/cli.py" in names
        for folder, inside in DATA_FOLDERS.items():
            files = [p for p in (REPO / folder).rglob("*") if p.suffix in DATA_SUFFIXES]
            assert files, folder
            for path in files:
                packed = f"{inside}/{path.relative_to(REPO / folder).as_posix()}"
                assert sha(wheel.read(packed)) == sha(path.read_bytes()), packed   # the same bytes


def test_installed_package_comes_from_the_venv_and_finds_its_defaults(installed) -> None:
    probe = run_in(installed, installed["python"], "-c",
                   "import dbw_gateway, dbw_gateway.tools.echo, dbw_gateway.resources as r;"
                   "print(dbw_gateway.__file__); print(dbw_gateway.tools.echo.__file__);"
                   "print(r.DEFAULT_CONFIG); print(r.DEFAULT_DBC)")
    assert probe.returncode == 0, probe.stderr
    package, echo, config, dbc = (Path(line) for line in probe.stdout.split())
    purelib = installed["purelib"]
    for path in (package, echo, config, dbc):
        assert path.is_relative_to(purelib), path                  # the venv's copy, not the checkout
        assert not path.is_relative_to(REPO)
    assert config == purelib / "dbw_gateway" / "data" / "config" / "gateway.yaml"
    assert config.read_bytes() == (REPO / "config" / "gateway.yaml").read_bytes()


def test_installed_check_validates_the_embedded_config_and_model(installed) -> None:
    config = installed["purelib"] / "dbw_gateway" / "data" / "config" / "gateway.yaml"
    check = run_in(installed, installed["script"], "check", config)
    assert check.returncode == 0, check.stderr
    assert "OK" in check.stdout
    assert "tdnn_default.onnx" in check.stdout or "tdnn" in check.stdout


def test_installed_sim_runs_on_the_embedded_default_from_any_folder(installed) -> None:
    sim = run_in(installed, installed["script"], "sim", "--scenario", "dlc", "--log", "drive.blf")
    assert sim.returncode == 0, sim.stderr
    assert (installed["cwd"] / "drive.blf").stat().st_size > 0


@pytest.mark.slow
def test_installed_demo_runs_from_any_folder(installed) -> None:
    demo = run_in(installed, installed["script"], "demo", "-o", "demo", timeout=900)
    assert demo.returncode == 0, demo.stderr
    assert "max path-tracking error improvement" in demo.stdout
    assert "model tdnn-" in demo.stdout                            # the embedded model was loaded
    assert (installed["cwd"] / "demo" / "warmup_g.png").stat().st_size > 0
