"""The embedded defaults (config, DBC, models) as files, wherever the package is installed.

Why importlib.resources: `pip install .` puts them inside the package (dbw_gateway/data/...), and an
editable install maps the same package names onto the repository's config/, dbc/ and models/
(pyproject.toml package-dir), so `dbw-gateway demo` finds them from any directory and the repository
keeps the one copy. Their layout is the repository's: the config's `../dbc/...` and `../models/...`
resolve in both.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from .errors import UserError


def data_file(folder: str, name: str) -> Path:
    """`name` in the embedded `folder` (config, dbc or models) as a path: configs resolve paths beside them."""
    resource = files(f"{__package__}.data.{folder}").joinpath(name)
    if not isinstance(resource, Path):   # e.g. a zip import: the config's relative paths could not resolve
        raise UserError(f"the embedded {folder}/{name} is not a file on disk ({resource}); "
                        f"install dbw-gateway unpacked (pip install)")
    return resource


DEFAULT_CONFIG = data_file("config", "gateway.yaml")     # the simulator / demo config (virtual bus)
DEFAULT_DBC = data_file("dbc", "dbw_steering.dbc")
