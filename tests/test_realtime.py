"""gateway/realtime.py: the daemon's latency levers parse strictly and never fail when refused."""

from __future__ import annotations

import contextlib
import gc
import os
import sys

import pytest

from dbw_gateway import realtime
from dbw_gateway.errors import UserError
from dbw_gateway.realtime import (
    DEFAULT_RT_PRIORITY,
    ENV,
    GIL_SWITCH_INTERVAL_S,
    RealtimeSettings,
    apply,
    apply_from_environment,
    parse,
    release_cpu_latency,
)


@pytest.fixture()
def restore():
    """Put the interpreter and this thread's scheduling back as they were."""
    interval = sys.getswitchinterval()
    cpus = os.sched_getaffinity(0)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    yield
    sys.setswitchinterval(interval)
    gc.unfreeze()
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), cpus)
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, int(tid), nice)


def test_empty_environment_gives_the_default_levers() -> None:
    settings = parse("")
    assert settings == RealtimeSettings()
    assert settings.switch_interval_s == GIL_SWITCH_INTERVAL_S and settings.gc_freeze
    assert settings.policy is None and settings.cpus is None and settings.nice is None


def test_parse_every_key() -> None:
    s = parse("sched=fifo:30 cpus=0,2-3 nice=-5 switch_ms=1 gc_freeze=off")
    assert (s.policy, s.priority) == ("fifo", 30)
    assert s.cpus == frozenset({0, 2, 3})
    assert s.nice == -5 and s.switch_interval_s == pytest.approx(0.001) and not s.gc_freeze
    assert parse("sched=rr").priority == DEFAULT_RT_PRIORITY
    assert parse("sched=other").priority == 0


@pytest.mark.parametrize("text, names", [
    ("sched=deadline", "sched=deadline"), ("sched=fifo:0", "priority"), ("sched=fifo:100", "priority"),
    ("cpus=3-1", "cpus=3-1"), ("cpus=x", "cpus=x"), ("nice=-21", "nice"), ("switch_ms=0", "switch_ms"),
    ("gc_freeze=maybe", "gc_freeze"), ("turbo=1", "turbo"), ("fifo", "fifo"),
    ("cpu_latency_us=-1", "cpu_latency_us"), ("cpu_latency_us=fast", "cpu_latency_us"),
])
def test_a_malformed_value_is_a_user_error_naming_the_variable(text: str, names: str) -> None:
    with pytest.raises(UserError) as err:
        parse(text)
    assert ENV in str(err.value) and names in str(err.value)


def test_cpu_latency_parses_and_defaults_to_no_request() -> None:
    assert parse("").cpu_latency_us is None
    assert parse("cpu_latency_us=0").cpu_latency_us == 0
    assert parse("sched=fifo:40 cpu_latency_us=20").cpu_latency_us == 20


def _pm_qos_target() -> int:
    """The kernel's current CPU wake-up latency target, read back from the PM QoS device."""
    with open(realtime.PM_QOS_DEVICE, "rb") as f:
        return int.from_bytes(f.read(4), sys.byteorder, signed=True)


@pytest.mark.skipif(not os.access(realtime.PM_QOS_DEVICE, os.R_OK | os.W_OK),
                    reason="no PM QoS device this process may write (root's, or absent)")
def test_cpu_latency_request_holds_while_the_process_runs_and_is_withdrawn() -> None:
    before = _pm_qos_target()
    try:
        lines = apply(RealtimeSettings(switch_interval_s=None, gc_freeze=False, cpu_latency_us=7))
        assert any(line.startswith("PM QoS CPU wake-up latency ≤ 7 µs") for line in lines), lines
        assert _pm_qos_target() == min(7, before)       # the kernel takes the strictest request
        apply(RealtimeSettings(switch_interval_s=None, gc_freeze=False, cpu_latency_us=3))
        assert _pm_qos_target() == min(3, before)       # replaced, not added
    finally:
        assert release_cpu_latency()
    assert _pm_qos_target() == before
    assert not release_cpu_latency()


def test_a_refused_cpu_latency_request_is_reported_not_raised(monkeypatch, tmp_path) -> None:
    monkeypatch.setattr(realtime, "PM_QOS_DEVICE", str(tmp_path / "no-such-device"))
    lines = apply(RealtimeSettings(switch_interval_s=None, gc_freeze=False, cpu_latency_us=0))
    assert any(line.startswith("PM QoS CPU wake-up latency ≤ 0 µs: not applied") for line in lines), lines
    assert not release_cpu_latency()


def test_apply_sets_the_switch_interval_and_freezes_startup_objects(restore) -> None:
    lines = apply(RealtimeSettings())
    assert sys.getswitchinterval() == pytest.approx(GIL_SWITCH_INTERVAL_S)
    assert gc.get_freeze_count() > 0
    assert any(line.startswith("GIL switch interval 0.5 ms") for line in lines)
    assert lines[-1].startswith("scheduling: ")


def test_a_refused_lever_is_reported_not_raised(restore) -> None:
    """A CPU this machine does not have: the kernel refuses (EINVAL); the daemon must still run."""
    missing = os.cpu_count() + 64
    lines = apply(RealtimeSettings(switch_interval_s=None, gc_freeze=False, cpus=frozenset({missing})))
    assert any("not applied" in line and str(missing) in line for line in lines)
    assert os.sched_getaffinity(0)   # unchanged, still runnable


def test_affinity_and_nice_reach_every_thread_of_the_process(restore) -> None:
    """Set on all threads (Zenoh's and onnxruntime's too), not only the caller's."""
    import threading
    started, stop = threading.Event(), threading.Event()
    ident: list[int] = []

    def worker() -> None:
        ident.append(threading.get_native_id())
        started.set()
        stop.wait(5)

    thread = threading.Thread(target=worker)
    thread.start()
    started.wait(5)
    try:
        cpu = min(os.sched_getaffinity(0))
        nice = min(19, os.getpriority(os.PRIO_PROCESS, 0) + 1)   # raising nice needs no privilege
        lines = apply(RealtimeSettings(switch_interval_s=None, gc_freeze=False, cpus=frozenset({cpu}),
                                       nice=nice))
        assert not any("not applied" in line for line in lines), lines
        assert os.sched_getaffinity(ident[0]) == {cpu}
        assert os.getpriority(os.PRIO_PROCESS, ident[0]) == nice
    finally:
        stop.set()
        thread.join()


def test_environment_variable_is_read(restore) -> None:
    lines = apply_from_environment({ENV: "switch_ms=2 gc_freeze=off"})
    assert sys.getswitchinterval() == pytest.approx(0.002)
    assert not any(line.startswith("gc.freeze") for line in lines)
