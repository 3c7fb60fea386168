"""`savn bench soak`: memory over a long random-policy run."""

from __future__ import annotations

from savn.commands import (
    add_bench_parser,
    config_from_args,
    nonneg_int,
    positive_int,
)


def register(groups) -> None:
    p = add_bench_parser(
        groups,
        "soak",
        help="RSS and RIR-cache size over a long random-policy run (memory must stay flat)",
        description="Step a batch env with uniformly random actions for --steps env steps "
        "(batch steps x --envs) and print resident memory and the RIR cache's size against its "
        "budget every --every env steps; exits 1 with --check if the memory the process holds "
        "(anonymous RSS on Linux, where mapped bakes are reported apart as file-backed; RSS "
        "elsewhere) drifts more than 5 %% after the first report or the cache exceeds its "
        "budget.",
        steps=1_000_000,
        steps_help="env steps in all",
        out="runs/bench/soak.json",
    )
    p.add_argument("--every", type=positive_int, default=100_000, help="env steps per report")
    p.add_argument("--seed", type=nonneg_int, default=0, help="env and action seed")
    p.add_argument("--check", action="store_true", help="exit 1 unless flat and within budget")
    p.add_argument(
        "--glibc-defaults",
        action="store_true",
        help="leave glibc's allocator settings alone (default: those `savn train` sets, "
        "savn.allocator.keep_freed_memory)",
    )
    p.set_defaults(func=cmd_soak)


def cmd_soak(args) -> int:
    from savn.bench import soak

    res = soak.run(
        config_from_args(args),
        args.envs,
        args.steps,
        args.every,
        args.seed,
        args.out,
        keep_freed=not args.glibc_defaults,
    )
    if args.check and (res["rss_drift_after_warmup"] > 0.05 or not res["cache_within_budget"]):
        return 1
    return 0
