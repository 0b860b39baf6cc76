"""dbw-gateway: learned feedforward steering compensation between planner and steering ECU."""

__version__ = "0.1.0"


def control_build() -> str:
    """"compiled" when the control cycle is the mypyc build (`make wheel`, what the car installs),
    else "pure Python". The daemon logs it at start-up; the benchmarks label their figures with it."""
    from . import core

    return "compiled" if (core.__file__ or "").endswith((".so", ".pyd")) else "pure Python"
