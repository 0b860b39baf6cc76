"""The embedded defaults: config/, dbc/ and models/ of the repository, installed as dbw_gateway.data.config,
dbw_gateway.data.dbc and dbw_gateway.data.models (pyproject.toml package-dir; one copy, in the repository).

This folder holds no data itself: it is the parent package those three map into, so that
importlib.resources finds them the same way in a wheel and in an editable install (gateway/resources.py).
"""
