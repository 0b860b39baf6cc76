"""Installed as dbw_gateway.data.models (pyproject.toml package-dir): the shipped TDNN and the baselines."""
