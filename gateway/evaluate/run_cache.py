"""Finished campaign tasks kept on disk, so a long campaign that stops (Ctrl-C, a reboot, a session's end)
resumes where it stopped instead of starting over.

`evaluate family --full` is hours of CPU on a small machine. Every task is a deterministic lockstep run
(or a warm-up and the runs after it), so a task's outcomes are a function of what it was given: the
task itself (cases, variant, options), the files it names (configs, models, and every file those
configs name: the DBC, a calibrated model) and the code and libraries that run it. The key hashes all
of that; an entry is used only under the same key, so a change to any of them re-runs the task and an
old entry is never mistaken for a current one. Entries are written as each task finishes (a temporary
file renamed into place: a stopped campaign never leaves half an entry behind).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import tempfile
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

# The libraries a lockstep run's numbers depend on (their versions go into every key).
_LIBRARIES = ("python-can", "cantools", "numpy", "scipy", "onnxruntime", "vehiclemodels", "scikit-learn")
# Bump when the entry format changes.
_FORMAT = 1


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """sha256 of the package's own files (code, DBC, embedded configs and models) and the libraries'
    versions: what runs a task besides the task's own inputs."""
    digest = hashlib.sha256(f"format {_FORMAT}\n".encode())
    root = Path(__file__).resolve().parents[1]
    for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    for name in _LIBRARIES:
        try:
            version = metadata.version(name)
        except metadata.PackageNotFoundError:
            version = "-"
        digest.update(f"{name}=={version}\n".encode())
    return digest.hexdigest()


def _named_files(value: Any, base: Path, out: set[Path]) -> None:
    """Every existing file a config's strings name (relative to the config's folder or absolute)."""
    if isinstance(value, dict):
        for item in value.values():
            _named_files(item, base, out)
    elif isinstance(value, list):
        for item in value:
            _named_files(item, base, out)
    elif isinstance(value, str) and ("/" in value or "." in value) and len(value) < 4096:
        path = Path(value) if Path(value).is_absolute() else base / value
        if path.is_file():
            out.add(path.resolve())


def _input_files(paths: list[Path]) -> list[Path]:
    """The given files and, for YAML configs among them, every file they name (one level deep, which
    covers a config's DBC and model; a calibrated config names its own model)."""
    files: set[Path] = set()
    for path in paths:
        path = Path(path)
        if not path.is_file():
            continue
        files.add(path.resolve())
        if path.suffix in (".yaml", ".yml"):
            with contextlib.suppress(yaml.YAMLError):   # its bytes are in the key; the run reports it
                _named_files(yaml.safe_load(path.read_text()), path.parent, files)
    return sorted(files)


@lru_cache(maxsize=256)
def _file_digest(path: Path, mtime_ns: int, size: int) -> bytes:
    """A file's sha256, once per version of it (a campaign's tasks name the same few configs and models)."""
    return hashlib.sha256(path.read_bytes()).digest()


@lru_cache(maxsize=256)
def _config_files(path: Path, mtime_ns: int, size: int) -> tuple[Path, ...]:
    return tuple(_input_files([path]))


def task_key(task: Any) -> str:
    """The key of one campaign task (campaign.Task): its fields, its files' bytes, the code."""
    digest = hashlib.sha256(code_fingerprint().encode() + b"\n" + repr(task).encode() + b"\n")
    variant = task.variant
    named = [Path(task.config_path)] + [Path(p) for p in (variant.config_path, variant.model_path) if p]
    files: set[Path] = set()
    for path in named:
        if path.is_file():
            st = path.stat()
            files.update(_config_files(path.resolve(), st.st_mtime_ns, st.st_size))
    for path in sorted(files):
        st = path.stat()
        digest.update(str(path).encode() + b"\0" + _file_digest(path, st.st_mtime_ns, st.st_size))
    return digest.hexdigest()


class RunCache:
    """Outcomes of finished tasks, one pickle per task key, in `folder`."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.hits = 0
        self.stored = 0

    def _path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.pkl"

    def load(self, key: str) -> list | None:
        """The task's outcomes, or None (not run yet, or an entry that cannot be read: run it again)."""
        path = self._path(key)
        try:
            with path.open("rb") as fh:
                entry = pickle.load(fh)
        except FileNotFoundError:
            return None
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError, TypeError):
            return None
        if not isinstance(entry, dict) or entry.get("key") != key:
            return None
        self.hits += 1
        return entry["outcomes"]

    def store(self, key: str, outcomes: list) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".pkl")
        try:
            with os.fdopen(fd, "wb") as fh:
                pickle.dump({"key": key, "outcomes": outcomes}, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        self.stored += 1
