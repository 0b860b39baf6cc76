"""The campaigns' run cache (gateway/evaluate/run_cache.py): a stopped campaign resumes with the same
outcomes, and an entry is never used once anything that decides a run has changed.

Closed-loop runs use evaluation seed 7, as the other evaluation tests do.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml

from dbw_gateway.evaluate.campaign import build_tasks, run_tasks
from dbw_gateway.evaluate.run_cache import RunCache, task_key
from dbw_gateway.evaluate.runner import Case, Variant
from tests.conftest import DEFAULT_CONFIG, REPO

SEED = 7
CASES = [Case(scenario="dlc", speed_kmh=30.0, seed=SEED, lookahead_gain_s=k, max_duration_s=8.0) for k in (0.3, 0.5)]


def _config_copy(tmp_path: Path) -> Path:
    """The shipped config with its DBC beside it (so the test can change the DBC's bytes)."""
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    dbc = tmp_path / "steering.dbc"
    shutil.copy((DEFAULT_CONFIG.parent / data["dbc"]).resolve(), dbc)
    data["dbc"] = dbc.name
    if isinstance(data.get("model"), dict) and "path" in data["model"]:
        data["model"]["path"] = str((DEFAULT_CONFIG.parent / data["model"]["path"]).resolve())
    path = tmp_path / "gateway.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_a_resumed_campaign_takes_finished_tasks_and_gives_the_same_outcomes(tmp_path):
    config = _config_copy(tmp_path)
    tasks = build_tasks(CASES, [Variant("original")], config, keep_series=False)
    first = RunCache(tmp_path / "runs")
    ran = run_tasks(tasks, config, jobs=1, progress=False, cache=first)
    assert first.hits == 0 and first.stored == len(tasks) == 2
    again = RunCache(tmp_path / "runs")
    resumed = run_tasks(tasks, config, jobs=1, progress=False, cache=again)
    assert again.hits == 2 and again.stored == 0
    assert [o.case for o in resumed] == [o.case for o in ran] == CASES
    assert [o.metrics.as_dict() for o in resumed] == [o.metrics.as_dict() for o in ran]
    assert ran[0].metrics.max_abs_lateral_error_m != ran[1].metrics.max_abs_lateral_error_m

    # half a campaign: one entry gone (a stop before it finished) and one unreadable: both run again
    keys = [task_key(t) for t in tasks]
    paths = [next((tmp_path / "runs").rglob(f"{k}.pkl")) for k in keys]
    paths[0].unlink()
    paths[1].write_bytes(b"not a pickle")
    third = RunCache(tmp_path / "runs")
    rerun = run_tasks(tasks, config, jobs=1, progress=False, cache=third)
    assert third.hits == 0 and third.stored == 2
    assert [o.metrics.as_dict() for o in rerun] == [o.metrics.as_dict() for o in ran]
    assert not list((tmp_path / "runs").rglob(".tmp-*"))


def test_the_key_follows_the_task_the_config_and_the_files_it_names(tmp_path):
    config = _config_copy(tmp_path)
    (task,) = build_tasks(CASES[:1], [Variant("original")], config, keep_series=False)
    key = task_key(task)
    assert task_key(task) == key
    (other_case,) = build_tasks(CASES[1:], [Variant("original")], config, keep_series=False)
    assert task_key(other_case) != key
    model = REPO / "models" / "tdnn_default.onnx"
    (compensated,) = build_tasks(CASES[:1], [Variant("tdnn", model)], config, keep_series=False)
    assert task_key(compensated) != key
    dbc = tmp_path / "steering.dbc"
    dbc.write_bytes(dbc.read_bytes() + b"\n")        # a file the config names: a new key
    assert task_key(task) != key
    changed = task_key(task)
    config.write_text(config.read_text() + "\n# edited\n")   # the config's own bytes
    assert task_key(task) != changed
