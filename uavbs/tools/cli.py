"""The `uavbs` command line: train, submit, status, logs, stop, fetch, export, carry, report,
evaluate, probe, bench, oracle."""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable

from uavbs.config import ConfigError
from uavbs.system.checkpoint import CheckpointError
from uavbs.system.results import ResultsError
from uavbs.tools.jobs_client import DEFAULT_JOBS_ADDRESS, JobsClientError, jobs_client


def _cmd_bench(args: argparse.Namespace) -> int:
    from uavbs.tools import bench, bench_trial, bench_trpo

    if args.what == "env":
        bench.print_env_table(bench.bench_env(repeats=args.repeats))
    elif args.what == "trpo":
        rows = bench_trpo.bench_trpo(args.iterations or 5, args.threads, args.only)
        bench_trpo.print_trpo_table(rows, args.threads)
    elif args.what == "trial":
        bench_trial.print_trial_table(bench_trial.bench_trial(args.iterations or 3))
    elif args.what == "grid":
        r = bench_trial.bench_grid()
        print(
            f"2 trials on 2 cores: parallel {r['parallel']:.1f} s, one after the other {r['sequential']:.1f} s, "
            f"ratio {r['ratio']:.2f} (target ≤ 0.6)"
        )
    elif args.what == "learning":
        from uavbs.tools.bench_learning import run_learning_comparison

        run_learning_comparison(args.out, seeds=args.seeds, only=args.only)
    return 0


def _cmd_oracle(args: argparse.Namespace) -> int:
    import numpy as np

    from uavbs.config import RADIO_NAMES, EnvConfig
    from uavbs.sim.reference import oracle_draws

    print(f"oracle vs heuristic, {args.draws} user draws of K=10 per radio (mean ± std)")
    print("| radio | heuristic sum-rate | oracle sum-rate | oracle / heuristic | oracle h (m) |")
    print("|---|---:|---:|---:|---:|")
    for radio in RADIO_NAMES:
        res = oracle_draws(EnvConfig(radio=radio), args.draws, args.samples)
        h = np.array([r.heuristic_sum_rate for r in res])
        o = np.array([r.sum_rate for r in res])
        q = np.array([r.ratio for r in res])
        z = np.array([r.position[2] for r in res])
        print(
            f"| {radio} | {h.mean():.2f} ± {h.std():.2f} | {o.mean():.2f} ± {o.std():.2f} | "
            f"{q.mean():.3f} ± {q.std():.3f} | {z.mean():.0f} ± {z.std():.0f} |"
        )
    return 0


DEFAULT_STORAGE = os.environ.get("UAVBS_STORAGE", "results")


def _cmd_train(args: argparse.Namespace) -> int:
    from uavbs.config import load_experiment

    exp = load_experiment(args.config, args.set)  # every trial validates before Ray starts
    from uavbs.system.experiment import run_experiment
    from uavbs.system.results import resolve_storage

    trials = run_experiment(exp, args.config, args.storage, resume=args.resume)
    where = f"{resolve_storage(args.storage)}/{exp.name}"
    return train_outcome(trials, where, args.config, args.storage, args.set)


def train_outcome(
    trials: dict[str, dict],
    where: str,
    config: str,
    storage: str,
    overrides: list[str] | None = None,
) -> int:
    """Print what a `train` run left and return its exit code: 0 all finished, 130 interrupted
    (with the --resume command, --set overrides included: a resume needs the same config), 1 a
    trial failed."""
    import shlex

    failed = [t for t, rec in trials.items() if rec.get("status") != "TERMINATED"]
    print(f"{len(trials) - len(failed)}/{len(trials)} trials finished; results in {where}")
    for t in failed:
        error = trials[t].get("error") or ""  # None in records read back from trials.parquet
        print(f"  not finished: {t} ({trials[t].get('status')}) {error[:300]}", file=sys.stderr)
    if failed and all(trials[t].get("status") in ("INTERRUPTED", "PENDING") for t in failed):
        sets = [x for item in overrides or [] for x in ("--set", item)]
        cmd = ["uavbs", "train", config, *sets, "--storage", storage, "--resume"]
        print(f"interrupted; continue with: {shlex.join(cmd)}", file=sys.stderr)
        return 130
    return 1 if failed else 0


def _cmd_submit(args: argparse.Namespace) -> int:
    import shlex
    import shutil
    import tempfile

    from uavbs.config import load_experiment

    exp = load_experiment(args.config, args.set)  # refuse a bad config before anything is sent
    from uavbs.system.results import resolve_storage, storage_environment

    storage = resolve_storage(args.storage)
    forwarded = storage_environment(storage, dict(os.environ))  # the job's processes reach it too
    cmd = ["uavbs", "train", "experiment.yaml", "--storage", storage]
    for item in args.set:
        cmd += ["--set", item]
    if args.resume:
        cmd.append("--resume")
    # the job's working dir: the config alone (Ray uploads it); removed also when submitting fails
    with tempfile.TemporaryDirectory(prefix="uavbs-job-") as work:
        shutil.copy(args.config, os.path.join(work, "experiment.yaml"))
        job = jobs_client(args.address).submit_job(
            entrypoint=shlex.join(cmd),
            runtime_env={"working_dir": work, "env_vars": forwarded},
            metadata={"experiment": exp.name, "storage": storage},
        )
    print(job)
    if forwarded:
        print(
            f"the job reads the storage with this shell's {', '.join(forwarded)}", file=sys.stderr
        )
    print(
        f"submitted experiment '{exp.name}' as job {job}; results in {storage}/{exp.name}",
        file=sys.stderr,
    )
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    client = jobs_client(args.address)
    if args.job:
        info = client.get_job_info(args.job)
        print(f"{args.job}\t{info.status}\t{info.message or ''}")
        return 0
    for j in client.list_jobs():
        print(
            f"{j.submission_id}\t{j.status}\t{(j.metadata or {}).get('experiment', '')}\t{j.entrypoint}"
        )
    return 0


def _cmd_logs(args: argparse.Namespace) -> int:
    client = jobs_client(args.address)
    if not args.follow:
        print(client.get_job_logs(args.job), end="")
        return 0
    import asyncio

    async def tail() -> None:
        async for lines in client.tail_job_logs(args.job):
            print(lines, end="", flush=True)

    asyncio.run(tail())
    info = client.get_job_info(args.job)  # the log ends with the job: say how it ended
    if str(info.status) == "SUCCEEDED":
        return 0
    print(f"{args.job}: {info.status} {info.message or ''}".rstrip(), file=sys.stderr)
    return 1


def _cmd_stop(args: argparse.Namespace) -> int:
    stopped = jobs_client(args.address).stop_job(args.job)
    print(f"{args.job}: {'stop requested' if stopped else 'not running'}")
    return 0


def _cmd_fetch(args: argparse.Namespace) -> int:
    from uavbs.system.results import fetch_experiment

    n = fetch_experiment(args.storage, args.experiment, args.to)
    print(f"fetched {n} files of '{args.experiment}' into {os.path.join(args.to, args.experiment)}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from uavbs.system.export import export_experiment

    done = export_experiment(args.storage, args.experiment, args.to, args.as_config)
    print(f"exported {len(done.trials)} finished trials of '{args.experiment}' into {done.folder}")
    for tid in done.trials:
        print(f"  {tid}")
    return 0


def _cmd_carry(args: argparse.Namespace) -> int:
    from uavbs.system.carry import carry_experiment

    done = carry_experiment(args.storage, args.experiment, args.to)
    print(
        f"carried {len(done.trials)} trials of '{args.experiment}' into {done.folder} "
        f"({done.size_bytes / 1e6:.1f} MB)"
    )
    for t in sorted(done.trials):
        print(f"  {t.trial_id}: from its checkpoint of iteration {t.iteration}")
    print(
        f"continue it elsewhere: cp -r {done.folder} <storage>/ && uavbs train "
        f"<storage>/{args.experiment}/config.yaml --storage <storage> --resume"
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from uavbs.tools.evaluate import evaluate, summary_table

    summary = evaluate(
        args.results,
        args.out,
        args.trial,
        args.iteration,
        args.episodes,
        args.seed,
        args.start,
        args.set,
        args.placements,
        args.steer,
    )
    print(summary_table(summary))
    print(f"trajectories.parquet and summary.csv in {args.out}", file=sys.stderr)
    return 0


def _cmd_probe(args: argparse.Namespace) -> int:
    from uavbs.tools.probe import probe_all

    table = probe_all(args.results, args.trial, args.episodes, args.seed, args.out)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if args.out:
        print(f"the table in {args.out}", file=sys.stderr)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from uavbs.tools.report import write_report

    path = write_report(
        args.results,
        args.out,
        smooth=args.smooth,
        oracle_draws=args.oracle_draws,
        reference_episodes=args.reference_episodes,
        finished_only=args.finished_only,
    )
    print(path.read_text())
    print(f"figures and summary in {path.parent}", file=sys.stderr)
    return 0


def _whole(least: int) -> Callable[[str], int]:
    """argparse's type for a whole number ≥ `least`."""

    def parse(text: str) -> int:
        if not text.isdigit() or int(text) < least:
            raise argparse.ArgumentTypeError(f"expected a whole number ≥ {least}, got {text!r}")
        return int(text)

    return parse


_count, _positive = _whole(0), _whole(1)


def _folder(text: str) -> str:
    """A local output folder, new or existing, but not a file (argparse's type): refused before
    any work rather than after it."""
    if os.path.exists(text) and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text!r} is a file, not a folder")
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uavbs", description=__doc__)
    parser.add_argument(
        "--debug", action="store_true", help="show the traceback of an error, not just its line"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser(
        "train", help="run an experiment grid (on RAY_ADDRESS, else an embedded local Ray)"
    )
    t.add_argument("config", help="experiment YAML (see configs/)")
    t.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a field"
    )
    t.add_argument(
        "--storage",
        default=DEFAULT_STORAGE,
        help="results folder or pyarrow URI (default: results)",
    )
    t.add_argument("--resume", action="store_true", help="continue an interrupted experiment")
    t.set_defaults(func=_cmd_train)

    s = sub.add_parser("submit", help="validate locally, then submit the experiment as a Ray Job")
    s.add_argument("config")
    s.add_argument(
        "--address", help=f"Ray Jobs address (default: RAY_JOBS_ADDRESS or {DEFAULT_JOBS_ADDRESS})"
    )
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument(
        "--storage", default=DEFAULT_STORAGE, help="results location as the cluster sees it"
    )
    s.add_argument("--resume", action="store_true")
    s.set_defaults(func=_cmd_submit)

    for name, func, helptext in (
        ("status", _cmd_status, "job status (all jobs without JOB)"),
        ("logs", _cmd_logs, "a job's logs"),
        ("stop", _cmd_stop, "stop a job"),
    ):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("job", nargs="?" if name == "status" else None)
        p.add_argument("--address")
        if name == "logs":
            p.add_argument("--follow", action="store_true", help="keep printing until the job ends")
        p.set_defaults(func=func)

    f = sub.add_parser("fetch", help="copy an experiment's parquet from storage to a local folder")
    f.add_argument("experiment")
    f.add_argument(
        "--to",
        required=True,
        type=_folder,
        help="local folder; the experiment lands in <to>/<experiment>",
    )
    f.add_argument("--storage", default=DEFAULT_STORAGE)
    f.set_defaults(func=_cmd_fetch)

    x = sub.add_parser(
        "export",
        help="the finished trials of an experiment in a compact, committable form (metrics, final "
        "evaluation and policy), pooled with earlier exports of it",
    )
    x.add_argument("experiment")
    x.add_argument(
        "--to", required=True, type=_folder, help="folder; the trials land in <to>/<experiment>"
    )
    x.add_argument("--storage", default=DEFAULT_STORAGE)
    x.add_argument(
        "--as",
        dest="as_config",
        metavar="CONFIG",
        help="export the trials that are grid points of this experiment file (the same trial "
        "config) as its trials, e.g. reward.yaml's r1 trials as radio.yaml's high-rise ones",
    )
    x.set_defaults(func=_cmd_export)

    c = sub.add_parser(
        "carry",
        help="a stopped experiment's latest checkpoints, metrics and Tune state in a small "
        "folder to commit, which `train --resume` continues on another machine once copied out",
    )
    c.add_argument("experiment")
    c.add_argument(
        "--to", required=True, type=_folder, help="folder; the state lands in <to>/<experiment>"
    )
    c.add_argument("--storage", default=DEFAULT_STORAGE)
    c.set_defaults(func=_cmd_carry)

    r = sub.add_parser(
        "report", help="the paper's figures, a summary and the claims table from parquet"
    )
    r.add_argument(
        "results", nargs="+", help="experiment folder(s) (with metrics/) or storage folder(s)"
    )
    r.add_argument("--out", default="report", type=_folder, help="output folder (default: report)")
    r.add_argument(
        "--smooth", type=_positive, default=5, help="rolling mean over this many iterations"
    )
    r.add_argument(
        "--oracle-draws", type=_positive, default=3, help="user placements for the oracle reference"
    )
    r.add_argument(
        "--reference-episodes",
        type=_positive,
        default=20,
        help="episodes of each reference policy (hover, fly-to, RSS rule) per group",
    )
    r.add_argument(
        "--finished-only",
        action="store_true",
        help="only trials that ran all their iterations (of a grid still running or interrupted)",
    )
    r.set_defaults(func=_cmd_report)

    e = sub.add_parser("evaluate", help="a trained policy's episodes beside the reference policies")
    e.add_argument("results", nargs="+", help="experiment folders (with tune/) or checkpoint files")
    e.add_argument(
        "--out", default="evaluation", type=_folder, help="output folder (default: evaluation)"
    )
    e.add_argument(
        "--trial",
        action="append",
        help="only trials whose id contains this (repeat: any of them)",
    )
    e.add_argument(
        "--iteration", type=int, help="the checkpoint of this iteration (default: the latest)"
    )
    e.add_argument("--episodes", type=_positive, default=20, help="mean-action episodes per policy")
    e.add_argument("--seed", type=int, default=10_000, help="seed of the first episode's env")
    e.add_argument(
        "--start", metavar="X,Y,H", help="start every episode here (m) instead of at random"
    )
    # `--start -2000,-2000,100`: a value that starts like a negative number is a value, not an option
    e._negative_number_matcher = re.compile(r"^-\d[\d.,eE+-]*$")
    e.add_argument(
        "--placements",
        type=_count,
        default=0,
        metavar="N",
        help="N cluster centres drawn from --seed, --episodes at each: the summary per placement "
        "(summary.csv) and over all, with the worst quadrant",
    )
    e.add_argument(
        "--set",
        action="append",
        metavar="env.FIELD=VALUE",
        help="change the trained trials' env config (repeat), e.g. env.belief_profile=calibrated",
    )
    e.add_argument(
        "--steer",
        choices=("mode", "mean"),
        help="a learned histogram filter's posterior flown by the Bayes filter policy's "
        "controller (to its most likely cell or its mean at h_max), not by its trunk",
    )
    e.set_defaults(func=_cmd_evaluate)

    q = sub.add_parser(
        "probe",
        help="what a recurrent policy's state holds of the cluster's offset (a linear probe)",
    )
    q.add_argument("results", nargs="+", help="experiment folders (with tune/) or checkpoint files")
    q.add_argument(
        "--trial", action="append", help="only trials whose id contains this (repeat: any of them)"
    )
    q.add_argument(
        "--episodes",
        type=_whole(4),
        default=200,
        help="episodes: the probe fits on half, tests on half",
    )
    q.add_argument("--seed", type=int, default=30_000, help="seed of the first episode's env")
    q.add_argument("--out", help="also write the table to this CSV file")
    q.set_defaults(func=_cmd_probe)

    b = sub.add_parser("bench", help="speed benchmarks (ratios within one run)")
    b.add_argument(
        "what", choices=["env", "trpo", "trial", "grid", "learning"], help="what to benchmark"
    )
    b.add_argument(
        "--repeats", type=_positive, default=5, help="env: episodes timed per batch size (median)"
    )
    b.add_argument(
        "--iterations",
        type=_positive,
        help="trpo (default 5) / trial (default 3): timed iterations after a warm-up",
    )
    b.add_argument(
        "--threads", type=_positive, default=1, help="trpo: torch threads for both implementations"
    )
    b.add_argument("--seeds", type=_positive, default=3, help="learning: seeds per curve")
    b.add_argument("--out", default="docs", type=_folder, help="learning: where the CSV and PNG go")
    b.add_argument(
        "--only",
        help="learning: run just this uavbs variant (or sb3-contrib), merged into learning.csv; "
        "trpo: just the uavbs rows whose label contains it (e.g. GRU), beside sb3-contrib",
    )
    b.set_defaults(func=_cmd_bench)
    o = sub.add_parser("oracle", help="oracle vs heuristic hover for the four radios")
    o.add_argument("--draws", type=_positive, default=5, help="user placements per radio")
    o.add_argument("--samples", type=_positive, default=256, help="Monte-Carlo draws per point")
    o.set_defaults(func=_cmd_oracle)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command. Expected refusals (a bad config, checkpoint, file, stored result, or an
    answer of the Ray Jobs API) print one `error:` line, exit 2 (1 for a refused job request);
    `--debug` shows their traceback instead. Anything else is a bug and keeps its traceback."""
    args = build_parser().parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")  # the command's figures go to files; a library import leaves it alone
    try:
        return args.func(args)
    except (ConfigError, CheckpointError, FileNotFoundError) as err:
        return _refused(args, err, f"error: {err}", 2)
    except (JobsClientError, ResultsError) as err:
        return _refused(args, err, f"error: {args.command}: {err}", 2)
    except (ConnectionError, RuntimeError, ValueError) as err:
        if _unreadable_parquet(err):
            return _refused(args, err, f"error: {args.command}: {err}", 2)
        if args.command not in ("submit", "status", "logs", "stop"):
            raise
        # the Jobs API answers refusals (e.g. a missing or wrong auth token) with these
        return _refused(args, err, f"error: {args.command}: {type(err).__name__}: {err}", 1)


def _unreadable_parquet(err: BaseException) -> bool:
    """A stored table that is not parquet (truncated, overwritten): Arrow's error names the file.
    Only a process that imported pyarrow can have met one."""
    arrow = sys.modules.get("pyarrow")
    return arrow is not None and isinstance(err, arrow.ArrowInvalid) and "Parquet" in str(err)


def _refused(args: argparse.Namespace, err: BaseException, line: str, code: int) -> int:
    if args.debug:
        raise err
    # uavbs's own errors say all there is; a system or Ray error may come from deeper down
    own = isinstance(err, ConfigError | CheckpointError | JobsClientError | ResultsError)
    hint = "" if own else " (uavbs --debug … shows where it came from)"
    print(line + hint, file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
