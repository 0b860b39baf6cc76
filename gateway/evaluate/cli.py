"""`dbw-gateway evaluate headline|sweep|drives|tune|family|settings`: closed-loop evaluation through the real gateway loop."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UserError
from ..resources import DEFAULT_CONFIG


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "evaluate", help="closed-loop evaluation: original (pass-through) vs compensated, on the simulator",
        description="Drive simulator scenarios with the real gateway loop between planner and ECU, once in "
                    "pass-through and once compensated (same seed, planner and plant), and report.")
    parser.add_argument("what", nargs="?", default="headline",
                        choices=("headline", "sweep", "drives", "tune", "family", "settings", "scaling"),
                        help="headline: the paper's DLC case over the planner family, both pairings (default); "
                             "sweep: speeds × delays × dynamics × scenarios; drives: held-out random roads "
                             "over the planner family; tune: the documented tuning; family: cars × actuators × "
                             "planners × rates × delays (covering design; --full for the product); settings: "
                             "each planner's rule / best settings on tuning seeds; scaling: one small campaign "
                             "on the pool and on Dask with 1, 2, 4 workers")
    parser.add_argument("-c", "--config", type=Path, default=DEFAULT_CONFIG, help="gateway config (model, gains)")
    parser.add_argument("-o", "--out", type=Path, default=None, help="report folder (default reports/<what>)")
    parser.add_argument("--variants", default=None,
                        help="comma list of original,tdnn,lead,bp,narx,lstm (default: all whose model exists)")
    parser.add_argument("--baselines", type=Path, default=None, help="folder with bp/narx/lstm .onnx")
    parser.add_argument("--seeds", default=None, help="comma list of seeds (default: the protocol's)")
    parser.add_argument("--lookahead", default=None, help="comma list of planner look-ahead gains k [s]")
    parser.add_argument("--dynamics", default=None, help="st, mb or st,mb")
    parser.add_argument("--speeds", default=None, help="sweep: comma list of km/h")
    parser.add_argument("--delays", default=None, help="sweep / family: comma list of s")
    parser.add_argument("--rates", default=None, help="family: only the plants at these command rates (comma list of Hz)")
    parser.add_argument("--settings", default=None,
                        help="family: only the plants at these planner settings (comma list of rule,best)")
    parser.add_argument("--tuning", action="store_true",
                        help="family: on tuning seeds (default 101) to diagnose a case; never the acceptance")
    parser.add_argument("--scenarios", default=None,
                        help="sweep / family: comma list of scenario names (family: dlc, uturn, road21, road22)")
    parser.add_argument("--roads", default=None, help="drives: comma list of road seeds (default: the held-out)")
    parser.add_argument("--full", action="store_true", help="family: the full product of the axes (hours of CPU)")
    parser.add_argument("--gateways", default=None, help="family: comma list of shipped,calibrated (default both)")
    parser.add_argument("--lateral-error", default=None, choices=("both", "published", "not-published"),
                        help="family: planner publishes its lateral error (default both)")
    parser.add_argument("--vehicles", default=None, help="family: comma list of cars (default all)")
    parser.add_argument("--actuators", default=None, help="family: comma list of actuators (default all)")
    parser.add_argument("--planners", default=None, help="family / settings: comma list of planners (default all)")
    parser.add_argument("--limit", type=int, default=None, help="family: only the first N plants of the design")
    parser.add_argument("--warmup-s", type=float, default=None,
                        help="headline / sweep / drives / family: the warm-up road's length in time (default the "
                             "protocol's; shorter only for smoke tests: the gain adaptation needs the protocol's)")
    parser.add_argument("--work", type=Path, default=None,
                        help="family: folder for per-car configs, cached calibrations and finished runs (a stopped "
                             "campaign resumes from it; default out/family-work)")
    parser.add_argument("--summarize-only", action="store_true",
                        help="family: recompute -o's summary.md/json and figure from its summary.json's cases with "
                             "this version's summary rules; drives nothing")
    parser.add_argument("--fresh", action="store_true",
                        help="family: run every task again instead of taking finished ones from --work's run cache")
    parser.add_argument("-j", "--jobs", type=int, default=None, help="worker processes (default: cores)")
    parser.add_argument("--cluster", default=None, metavar="ADDRESS",
                        help="run the campaign on an existing Dask distributed scheduler (e.g. tcp://host:8786) "
                             "instead of the local process pool; same results")
    parser.add_argument("--stage", default="all", choices=("all", "gains"),
                        help="tune: every step, or the compensator gains alone at the rule's look-ahead")
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=run)
    return parser


def _floats(text: str | None, what: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UserError(f"--{what}: {text!r} is not a comma list of numbers") from None


def _ints(text: str | None, what: str) -> tuple[int, ...] | None:
    values = _floats(text, what)
    return None if values is None else tuple(int(v) for v in values)


def _words(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(w.strip() for w in text.split(",") if w.strip())


def _settings(text: str | None) -> tuple[str, ...] | None:
    from .family_design import SETTING_KINDS

    kinds = _words(text)
    for kind in kinds or ():
        if kind not in SETTING_KINDS:
            raise UserError(f"--settings: {kind!r} unknown (known: {', '.join(SETTING_KINDS)})")
    return kinds


def warmup_from(seconds: float | None):
    """The protocol's warm-up, or one of `seconds` (validated: the drive can take twice that, capped)."""
    from .warmup import MAX_WARMUP_S, Warmup

    if seconds is None:
        return Warmup()
    if not 0 < seconds <= MAX_WARMUP_S / 2:
        raise UserError(f"--warmup-s: {seconds:g} must be in (0, {MAX_WARMUP_S / 2:g}] s "
                        f"(the drive can take twice that, capped at {MAX_WARMUP_S:g} s)")
    return Warmup(duration_s=seconds)


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from . import drives, family, headline, scaling, settings, sweep, tuning
    from .campaign import use_cluster

    use_cluster(args.cluster)
    config_path = args.config.resolve()
    base = load_config(config_path)
    out = args.out or Path("reports") / args.what
    common = dict(config_path=config_path, base=base, out_dir=out, jobs=args.jobs,
                  progress=not args.no_progress, baselines_dir=args.baselines,
                  variants=list(_words(args.variants) or ()) if args.variants else None)
    warmup = warmup_from(args.warmup_s)
    if args.what == "headline":
        headline.run_headline(seeds=_ints(args.seeds, "seeds"), lookaheads=_floats(args.lookahead, "lookahead"),
                              dynamics=(_words(args.dynamics) or ("st",))[0], warmup=warmup, **common)
    elif args.what == "sweep":
        sweep.run_sweep(seeds=_ints(args.seeds, "seeds"), speeds=_floats(args.speeds, "speeds"),
                        delays=_floats(args.delays, "delays"), dynamics=_words(args.dynamics),
                        scenarios=_words(args.scenarios), warmup=warmup, **common)
    elif args.what == "drives":
        drives.run_drives(seeds=_ints(args.seeds, "seeds"), lookaheads=_floats(args.lookahead, "lookahead"),
                          roads=_ints(args.roads, "roads"), warmup=warmup, **common)
    elif args.what == "family" and args.summarize_only:
        family.resummarize(out)
    elif args.what == "family":
        lateral = {None: None, "both": (False, True), "published": (True,), "not-published": (False,)}[args.lateral_error]
        gateways = _words(args.gateways)
        for name in gateways or ():
            if name not in family.GATEWAYS:
                raise UserError(f"--gateways: {name!r} unknown (known: {', '.join(family.GATEWAYS)})")
        family.run_family(config_path=config_path, base=base, out_dir=out, jobs=args.jobs,
                          progress=not args.no_progress, full=args.full, seeds=_ints(args.seeds, "seeds"),
                          gateways=gateways, lateral=lateral, work_dir=args.work, limit=args.limit,
                          vehicles=_words(args.vehicles), actuators=_words(args.actuators),
                          planners=_words(args.planners), scenarios=_words(args.scenarios),
                          warmup=warmup, rates=_floats(args.rates, "rates"), delays=_floats(args.delays, "delays"),
                          setting_kinds=_settings(args.settings), tuning=args.tuning,
                          fresh=args.fresh)
    elif args.what == "settings":
        settings.run_settings(config_path=config_path, base=base, out_dir=out, jobs=args.jobs,
                              progress=not args.no_progress, seeds=_ints(args.seeds, "seeds"),
                              planner_names=_words(args.planners),
                              compensated=args.variants is None or "tdnn" in (_words(args.variants) or ()))
    elif args.what == "scaling":
        scaling.run_scaling(config_path=config_path, base=base, out_dir=out)
    else:
        tuning.run_tuning(seeds=_ints(args.seeds, "seeds"), stage=args.stage, **common)
    return 0
