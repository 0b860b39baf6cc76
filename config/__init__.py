"""Installed as dbw_gateway.data.config (pyproject.toml package-dir): the embedded default configs."""
