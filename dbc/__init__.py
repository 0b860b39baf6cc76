"""Installed as dbw_gateway.data.dbc (pyproject.toml package-dir): the embedded default DBC."""
