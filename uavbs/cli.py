"""The `uavbs` command line: train, submit, status, logs, stop, fetch, report, bench, oracle."""

from __future__ import annotations

import argparse
import sys

from uavbs.config import ConfigError


def _cmd_bench(args: argparse.Namespace) -> int:
    from uavbs import bench

    if args.what == "env":
        bench.print_env_table(bench.bench_env(seconds=args.seconds))
        return 0
    raise ConfigError(f"bench: unknown benchmark {args.what!r}")


def _cmd_oracle(args: argparse.Namespace) -> int:
    import numpy as np

    from uavbs.config import RADIO_NAMES, EnvConfig
    from uavbs.reference import oracle_hover

    print(f"oracle vs heuristic, {args.draws} user draws of K=10 per radio (mean ± std)")
    print("| radio | heuristic sum-rate | oracle sum-rate | oracle / heuristic | oracle h (m) |")
    print("|---|---:|---:|---:|---:|")
    for radio in RADIO_NAMES:
        cfg = EnvConfig(radio=radio)
        res = []
        for d in range(args.draws):
            rng = np.random.default_rng(d)
            rad = cfg.cluster_radius * np.sqrt(rng.random(cfg.num_users))
            ang = 2 * np.pi * rng.random(cfg.num_users)
            users = np.array(cfg.cluster_center) + np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)
            res.append(oracle_hover(cfg, users, samples=args.samples))
        h = np.array([r.heuristic_sum_rate for r in res])
        o = np.array([r.sum_rate for r in res])
        q = np.array([r.ratio for r in res])
        z = np.array([r.position[2] for r in res])
        print(f"| {radio} | {h.mean():.2f} ± {h.std():.2f} | {o.mean():.2f} ± {o.std():.2f} | "
              f"{q.mean():.3f} ± {q.std():.3f} | {z.mean():.0f} ± {z.std():.0f} |")  # fmt: skip
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uavbs", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bench", help="speed benchmarks (ratios within one run)")
    b.add_argument("what", choices=["env"], help="what to benchmark")
    b.add_argument("--seconds", type=float, default=1.0, help="time budget per measurement")
    b.set_defaults(func=_cmd_bench)
    o = sub.add_parser("oracle", help="oracle vs heuristic hover for the four radios")
    o.add_argument("--draws", type=int, default=5, help="user placements per radio")
    o.add_argument("--samples", type=int, default=256, help="Monte-Carlo draws per point")
    o.set_defaults(func=_cmd_oracle)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
