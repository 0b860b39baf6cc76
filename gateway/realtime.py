"""Process-level latency levers, applied once by the daemon after start-up (`apply_from_environment`).

Why these: a command waits in user space for three things besides our own compute. (1) The GIL:
CPython hands it to a waiting thread only every switch interval (5 ms by default), so a receive
thread woken by a command can wait that long behind the telemetry sender or the other bus's thread.
(2) The cyclic garbage collector: a full collection walks every object of the process (onnxruntime,
cantools, numpy, Zenoh bindings: tens of thousands), a pause of milliseconds at a random cycle;
`gc.freeze()` after start-up moves everything built so far out of the collector's sight, so later
collections only see what the cycles themselves allocate. (3) The kernel scheduler: with other
processes busy on every core, a woken thread waits for its time slice; SCHED_FIFO (or a lower nice
value) puts the gateway's threads first. (4) Idle states: on a machine that is otherwise idle, a
core left idle between commands drops into a power-saving state and wakes slowly, with cold caches:
the same command costs several times its warm time (docs/performance.md). `cpu_latency_us=N` asks
the kernel's PM QoS (/dev/cpu_dma_latency, held open for the process's life) to keep every core in
idle states that wake within N µs; 0 keeps them polling, at the price of power and heat (the cores
never rest), so it is opt-in. The first two are always applied; the scheduler and PM QoS only on
request and only where the system allows it (they never make the daemon fail).

Opt-in, by environment (by hand, or the shipped systemd unit: `sched=fifo:40` with LimitRTPRIO=40,
so a refusal is a warning here and never a failed start; see docs/performance.md):

    DBW_GATEWAY_REALTIME="sched=fifo:50 cpus=1"      # SCHED_FIFO priority 50, pinned to CPU 1
    DBW_GATEWAY_REALTIME="nice=-5"                   # stay SCHED_OTHER, nice -5
    DBW_GATEWAY_REALTIME="sched=fifo:40 cpu_latency_us=0"   # and no deep idle states while running
    DBW_GATEWAY_REALTIME="switch_ms=5 gc_freeze=off" # the interpreter's defaults (for A/B benchmarks)

Scheduler and affinity are set on every thread the process has at the call (Zenoh's and
onnxruntime's included: any of them may hold the GIL a receive thread waits for) and are inherited
by threads started after it (the receive threads: call this before `GatewayLoop.start()`).
"""

from __future__ import annotations

import gc
import logging
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass

from .errors import UserError

log = logging.getLogger(__name__)

ENV = "DBW_GATEWAY_REALTIME"
# 0.5 ms: a woken receive thread waits at most this long for the GIL, far below the 50 ms command
# period and twice a CAN frame time, at a few % more interpreter switching (docs/performance.md).
GIL_SWITCH_INTERVAL_S = 0.0005
# SCHED_FIFO/RR priority when none is given: below the kernel's threaded interrupt handlers (FIFO 50
# by default), so the CAN driver's own interrupt thread still runs before us.
DEFAULT_RT_PRIORITY = 40
# The kernel's PM QoS request for CPU wake-up latency: a 32-bit µs value written to this file holds
# while the file stays open (Documentation/power/pm_qos_interface.rst).
PM_QOS_DEVICE = "/dev/cpu_dma_latency"
_KEYS = "sched, cpus, nice, switch_ms, gc_freeze, cpu_latency_us"
_pm_qos_fd: int | None = None       # this process's open PM QoS request, if any
_POLICIES = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR", "other": "SCHED_OTHER"}


@dataclass(frozen=True)
class RealtimeSettings:
    """What `apply` does. None = leave as the process was started (systemd may have set it)."""

    switch_interval_s: float | None = GIL_SWITCH_INTERVAL_S
    gc_freeze: bool = True
    policy: str | None = None          # "fifo" | "rr" | "other"
    priority: int = 0                  # 1-99 for fifo/rr
    cpus: frozenset[int] | None = None
    nice: int | None = None
    cpu_latency_us: int | None = None  # PM QoS wake-up latency bound for every core; None = no request


def parse(text: str) -> RealtimeSettings:
    """`DBW_GATEWAY_REALTIME`'s value: space-separated key=value items (see the module doc)."""
    values: dict = {}
    for item in text.split():
        key, sep, value = item.partition("=")
        if not sep or not value:
            raise UserError(f"{ENV}: '{item}' is not key=value (keys: {_KEYS})")
        try:
            if key == "sched":
                name, _, prio = value.partition(":")
                if name not in _POLICIES:
                    raise ValueError(f"policy must be one of {', '.join(_POLICIES)}")
                values["policy"] = name
                values["priority"] = 0 if name == "other" else int(prio or DEFAULT_RT_PRIORITY)
                if name != "other" and not 1 <= values["priority"] <= 99:
                    raise ValueError("priority must be 1-99")
            elif key == "cpus":
                values["cpus"] = frozenset(_cpu_list(value))
            elif key == "nice":
                values["nice"] = int(value)
                if not -20 <= values["nice"] <= 19:
                    raise ValueError("nice must be -20..19")
            elif key == "switch_ms":
                ms = float(value)
                if not 0.0 < ms <= 1000.0:
                    raise ValueError("switch_ms must be in (0, 1000]")
                values["switch_interval_s"] = ms / 1000.0
            elif key == "gc_freeze":
                if value not in ("on", "off", "1", "0"):
                    raise ValueError("gc_freeze must be on or off")
                values["gc_freeze"] = value in ("on", "1")
            elif key == "cpu_latency_us":
                values["cpu_latency_us"] = int(value)
                if not 0 <= values["cpu_latency_us"] <= 2_000_000_000:
                    raise ValueError("cpu_latency_us must be 0 or more (µs)")
            else:
                raise ValueError(f"unknown key (keys: {_KEYS})")
        except ValueError as exc:
            raise UserError(f"{ENV}: {item}: {exc}") from None
    return RealtimeSettings(**values)


def _cpu_list(text: str) -> list[int]:
    """'1', '0,1' or '0-3' (the kernel's cpulist syntax)."""
    cpus: list[int] = []
    for part in text.split(","):
        lo, dash, hi = part.partition("-")
        first, last = int(lo), int(hi) if dash else int(lo)
        if first < 0 or last < first:
            raise ValueError(f"bad CPU range '{part}'")
        cpus.extend(range(first, last + 1))
    return cpus


def _threads() -> list[int]:
    """Kernel thread ids of this process (Linux /proc), or [0] = the calling thread elsewhere."""
    try:
        return sorted(int(tid) for tid in os.listdir("/proc/self/task"))
    except OSError:
        return [0]


def _for_every_thread(what: str, call) -> str:
    tids = _threads()
    failed: list[str] = []
    for tid in tids:
        try:
            call(tid)
        except ProcessLookupError:      # a thread that ended meanwhile
            continue
        except OSError as exc:          # EPERM without the privilege, EINVAL for a CPU not present
            failed.append(exc.strerror or str(exc))
    if failed:
        raise PermissionError(f"{what}: {failed[0]}")
    return f"{what} on {len(tids)} threads"


def apply(settings: RealtimeSettings) -> list[str]:
    """Apply the levers; returns one line per lever saying what took effect (also logged).

    A lever the system refuses (no privilege, CPU not present, no such call on this OS) is logged
    as a warning and skipped: the gateway runs, only with more latency under load.
    """
    applied: list[str] = []

    def note(line: str) -> None:
        applied.append(line)
        log.info("realtime: %s", line)

    def refused(what: str, exc: Exception) -> None:
        applied.append(f"{what}: not applied ({exc})")
        log.warning("realtime: %s not applied (%s); running without it", what, exc)

    if settings.switch_interval_s is not None:
        sys.setswitchinterval(settings.switch_interval_s)
        note(f"GIL switch interval {sys.getswitchinterval() * 1e3:g} ms")
    if settings.cpus is not None:
        cpus = settings.cpus
        try:
            note(_for_every_thread(f"CPU affinity {sorted(cpus)}", lambda tid: os.sched_setaffinity(tid, cpus)))
        except (PermissionError, AttributeError) as exc:
            refused(f"CPU affinity {sorted(cpus)}", exc)
    if settings.nice is not None:
        nice = settings.nice
        try:
            note(_for_every_thread(f"nice {nice}", lambda tid: os.setpriority(os.PRIO_PROCESS, tid, nice)))
        except (PermissionError, AttributeError) as exc:
            refused(f"nice {nice}", exc)
    if settings.policy is not None:
        what = f"{_POLICIES[settings.policy]} priority {settings.priority}"
        try:
            policy = getattr(os, _POLICIES[settings.policy])
            param = os.sched_param(settings.priority)
            note(_for_every_thread(what, lambda tid: os.sched_setscheduler(tid, policy, param)))
        except (PermissionError, AttributeError) as exc:
            refused(what, exc)
    if settings.cpu_latency_us is not None:
        what = f"PM QoS CPU wake-up latency ≤ {settings.cpu_latency_us} µs"
        try:
            hold_cpu_latency(settings.cpu_latency_us)
            note(f"{what} ({PM_QOS_DEVICE} held open)")
        except OSError as exc:
            refused(what, exc)
    if settings.gc_freeze:
        gc.collect()
        gc.freeze()
        note(f"gc.freeze: {gc.get_freeze_count()} start-up objects out of the collector's sight")
    note(describe_scheduling())
    return applied


def hold_cpu_latency(microseconds: int) -> None:
    """Ask PM QoS to keep wake-up latency of every core ≤ `microseconds` until release or exit.

    A second call replaces this process's request. Raises OSError (no such device, no permission:
    the file is root's unless a udev rule grants it).
    """
    global _pm_qos_fd
    fd = os.open(PM_QOS_DEVICE, os.O_WRONLY)
    try:
        os.write(fd, int(microseconds).to_bytes(4, sys.byteorder, signed=True))
    except OSError:
        os.close(fd)
        raise
    release_cpu_latency()
    _pm_qos_fd = fd


def release_cpu_latency() -> bool:
    """Withdraw this process's PM QoS request (closing the file does it). True if one was held."""
    global _pm_qos_fd
    if _pm_qos_fd is None:
        return False
    os.close(_pm_qos_fd)
    _pm_qos_fd = None
    return True


def describe_scheduling() -> str:
    """The scheduling the process now runs with (also what systemd set before exec)."""
    try:
        names = {getattr(os, name): name for name in _POLICIES.values() if hasattr(os, name)}
        policy = names.get(os.sched_getscheduler(0), "other")
        priority = os.sched_getparam(0).sched_priority
        cpus = sorted(os.sched_getaffinity(0))
        nice = os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError):
        return "scheduling: not reported on this system"
    return f"scheduling: {policy} priority {priority}, nice {nice}, CPUs {cpus}"


def apply_from_environment(environ: Mapping[str, str] = os.environ) -> list[str]:
    """The daemon's one call: the default levers plus whatever `DBW_GATEWAY_REALTIME` asks for."""
    return apply(parse(environ.get(ENV, "")))
