"""The ``thesis-rl`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..executors import EXECUTORS
from ..paths import PROFILES


def _executor_options(args: argparse.Namespace) -> dict:
    """The executor options given on the command line (the others come from the environment)."""
    names = {
        "address": args.address, "partition": args.partition, "time_limit": args.time_limit,
        "retries": args.ray_retries, "slurm_set": args.slurm_set, "slurm_setup": args.slurm_setup,
        "detach": getattr(args, "detach", None) or None,
    }  # fmt: skip
    return {k: v for k, v in names.items() if v is not None}


def _figures(args: argparse.Namespace) -> int:
    from ..executors import ExecutorError
    from . import batch

    if args.list:
        for spec in batch.FIGURES:
            print(spec.slug)
        return 0
    try:
        return batch.run_batch(
            profile=args.profile,
            only=args.only,
            keep_going=args.keep_going,
            seed=args.seed,
            progress=not args.quiet,
            executor=args.executor,
            workers=args.workers,
            device=args.device,
            compile=args.compile,
            **_executor_options(args),
        )
    except (KeyError, ValueError, ExecutorError) as exc:
        print(f"thesis-rl figures: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2


def _car(args: argparse.Namespace) -> int:
    from ..agents.ddacvar import DDACVaRConfig
    from ..car import variants as cv
    from ..car.loop import CarRunConfig
    from ..executors import Detached, ExecutorError, GridError, executor_from, run_device

    try:
        cases = [cv.parse_case(c) for c in args.case]
        seeds = None if args.seeds is None else cv.parse_seeds(args.seeds)
        agent_over = cv.parse_overrides(args.set, DDACVaRConfig)
        run_over = cv.parse_overrides(args.run_set, CarRunConfig)
        if args.compile:
            run_over["compile"] = True
        agents = args.agent
        if agents is None:  # the static objective is the CVaR agent's
            agents = ["CVaR"] if args.objective == "static" else ["Mean", "CVaR"]
        variant = cv.Variant(
            args.profile, tuple(cases), tuple(agents), None if seeds is None else tuple(seeds),
            agent_over, run_over, args.steps, args.objective,
        )  # fmt: skip
        configs = variant.configs()  # bad settings fail here, before anything trains
        if args.workers < 1:
            raise ValueError(f"--workers must be a positive integer, got {args.workers}")
        options = _executor_options(args)
        ex = executor_from(args.executor, args.workers, **options)  # a bad choice fails here
        run_device(args.device)
    except ValueError as exc:
        print(f"thesis-rl car: {exc}", file=sys.stderr)
        return 2
    print(
        f"{len(configs)} runs at profile {args.profile}, {configs[0].total_steps} steps each, "
        f"executor {ex.name} (finished runs are reused)",
        file=sys.stderr,
    )
    try:
        results = cv.run_variant(
            variant, workers=args.workers, root=args.runs, out=args.out, executor=ex.name,
            device=args.device, **options,
        )  # fmt: skip
    except (ValueError, ExecutorError) as exc:
        print(f"thesis-rl car: {exc}", file=sys.stderr)
        return 2
    except Detached as exc:
        print(f"thesis-rl car: {exc}", file=sys.stderr)
        return 0
    except GridError as exc:
        print(f"thesis-rl car: {exc}", file=sys.stderr)
        return 1
    print(cv.variant_report(results, None if args.selection == "both" else args.selection))
    if args.out is not None:
        print(f"results written to {args.out}", file=sys.stderr)
    return 0


def _dataset_generate(args: argparse.Namespace) -> int:
    from ..executors import ExecutorError
    from ..offline import generate as gen
    from ..offline.behaviour import BehaviourTargetMissed
    from ..runs import NonFiniteLossError

    try:
        made = gen.submit_medium_dataset(
            profile=args.profile, seed=args.seed, root=args.datasets, runs_root=args.runs,
            executor=args.executor, device=args.device, **_executor_options(args),
        )  # fmt: skip
        dataset = gen.load_generated_dataset(made, args.datasets)
    except (ValueError, ExecutorError, BehaviourTargetMissed, NonFiniteLossError) as exc:
        print(f"thesis-rl dataset generate: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError | ExecutorError) else 1
    from ..offline.datasets import load_minari

    _print_report(load_minari(dataset.id, root=args.datasets))
    behaviour = dataset.storage.metadata.get("thesis_rl", {}).get("behaviour", {})
    data_path = Path(dataset.storage.data_path)
    size = sum(f.stat().st_size for f in data_path.rglob("*") if f.is_file())
    print(f"stored in     {data_path.parent} ({size / 2**20:.1f} MiB)")
    if behaviour:
        print(
            f"behaviour     {behaviour['run']}: evaluation return "
            f"{behaviour['final_eval_return']:.1f} after {behaviour['steps']} steps"
        )
    return 0


def _print_report(data, speed_limit: float = 4.0) -> None:
    from ..offline.datasets import dataset_report

    r = dataset_report(data, speed_limit=speed_limit)
    print(f"dataset       {data.metadata.get('dataset_id') or data.metadata.get('name')}")
    print(f"transitions   {r['transitions']} in {r['episodes']} episodes")
    if r["mean_return"] is not None:
        score = r["normalized_score"]
        norm = "" if score is None else f" (D4RL-normalised score {score:.1f})"
        print(f"mean return   {r['mean_return']:.1f}{norm}")
    if r["speeding_share"] is not None:
        print(f"x_velocity > {speed_limit:g}: {100 * r['speeding_share']:.1f}% of steps")


def _dataset_info(args: argparse.Namespace) -> int:
    from ..offline.datasets import load_dataset
    from ..offline_data import DatasetError

    try:
        data = load_dataset(args.source)
    except DatasetError as exc:
        print(f"thesis-rl dataset info: {exc}", file=sys.stderr)
        return 2
    _print_report(data, args.speed_limit)
    return 0


def _book(args: argparse.Namespace) -> int:
    from .book import BookError, build_book

    try:
        index = build_book(args.profile, args.out)
    except BookError as exc:
        print(f"thesis-rl book: {exc}", file=sys.stderr)
        return 2
    print(index)
    return 0


def _runs_selection(args: argparse.Namespace) -> tuple[Path, list]:
    from .. import run_cache

    root = Path(args.root) if args.root else run_cache.cache_root(args.profile)
    return root, run_cache.list_runs(root, kind=args.kind)


def _runs_list(args: argparse.Namespace) -> int:
    from .. import run_cache

    root, runs = _runs_selection(args)
    if not runs:
        what = f" of kind {args.kind!r}" if args.kind else ""
        print(f"no runs{what} under {root}", file=sys.stderr)
        return 1
    print(run_cache.runs_table(runs))
    counts = {s: sum(r.status == s for r in runs) for s in ("finished", "partial", "locked")}
    print(f"\n{len(runs)} runs under {root}: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    return 0


def _runs_show(args: argparse.Namespace) -> int:
    from .. import run_cache

    root = Path(args.root) if args.root else run_cache.cache_root(args.profile)
    try:
        print(run_cache.show_run(run_cache.find_cached_run(args.run, root)))
    except run_cache.RunNotFound as exc:
        print(f"thesis-rl runs show: {exc}", file=sys.stderr)
        return 2
    return 0


def _runs_export(args: argparse.Namespace) -> int:
    from .. import run_cache

    root, runs = _runs_selection(args)
    try:
        if args.run:
            runs = [run_cache.find_cached_run(name, root) for name in args.run]
    except run_cache.RunNotFound as exc:
        print(f"thesis-rl runs export: {exc}", file=sys.stderr)
        return 2
    if not runs:
        print(f"no runs to export under {root}", file=sys.stderr)
        return 1
    paths = run_cache.export_runs(runs, args.format)
    print(f"exported {len(paths)} runs as {args.format} under {root}")
    if args.format == "tensorboard":
        print(f"open them with: tensorboard --logdir {root}")
    return 0


def _readme(args: argparse.Namespace) -> int:
    from . import report

    try:
        if args.check:
            if report.readme_is_current():
                return 0
            print(
                "thesis-rl readme: README.md's results table differs from results/*.json; "
                "run `thesis-rl readme` to rewrite it",
                file=sys.stderr,
            )
            return 1
        changed = report.update_readme()
    except (FileNotFoundError, ValueError) as exc:
        print(f"thesis-rl readme: {exc}", file=sys.stderr)
        return 2
    print(f"{report.readme_path()}: {'results table rewritten' if changed else 'up to date'}")
    return 0


#: The flags of where the runs train: (flag, argparse keywords). Each default is None, so that the
#: flag's variable (named in its help) or the executor's own default decides.
EXECUTOR_FLAGS: tuple[tuple[str, dict], ...] = (
    ("--executor", {"choices": EXECUTORS, "help": "local processes (the default; "
     "$THESIS_RL_EXECUTOR), a Ray cluster, or Slurm jobs through submitit"}),
    ("--address", {"metavar": "HOST:PORT", "help": "ray: the cluster to join (or auto); default: "
     "start a local one ($THESIS_RL_RAY_ADDRESS)"}),
    ("--partition", {"help": "submitit: the Slurm partition ($THESIS_RL_SLURM_PARTITION)"}),
    ("--time-limit", {"type": int, "metavar": "MINUTES", "help": "submitit: each job's time limit "
     "(default: the partition's, as Slurm gives a job that asks for none; $THESIS_RL_SLURM_TIME)"}),
    ("--slurm-set", {"nargs": "+", "action": "extend", "metavar": "NAME=VALUE",
     "help": "submitit: any sbatch option of the jobs, e.g. account=proj qos=normal mem=8G "
     "($THESIS_RL_SLURM_SET, space-separated)"}),
    ("--slurm-setup", {"action": "append", "metavar": "LINE", "help": "submitit: a shell line each "
     "job runs before its run, e.g. 'module load cuda' (repeat for more; $THESIS_RL_SLURM_SETUP, "
     "one per line)"}),
    ("--ray-retries", {"type": int, "metavar": "N", "help": "ray: reruns of a run whose worker "
     "died, resuming from its checkpoint (default 2; $THESIS_RL_RAY_RETRIES)"}),
    ("--device", {"choices": ("cpu", "cuda"), "help": "train the runs on this device (default "
     "cpu; $THESIS_RL_DEVICE); a run on cuda is a run of its own, beside the CPU's"}),
)  # fmt: skip


def _add_executor_arguments(parser: argparse.ArgumentParser, with_compile: bool = True) -> None:
    """--executor and its options, --device (and --compile): where and how the runs train."""
    group = parser.add_argument_group(
        "where the runs train", "see docs/cluster.md; each flag's default comes from its variable"
    )
    for flag, keywords in EXECUTOR_FLAGS:
        group.add_argument(flag, default=None, **keywords)
    if with_compile:
        group.add_argument(
            "--compile", action="store_true",
            help="compile the Car runs' DDACVaR updates once per worker (runs of their own, not "
            "the eager ones; docs/throughput.md; $THESIS_RL_COMPILE)",
        )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests)."""
    parser = argparse.ArgumentParser(prog="thesis-rl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    fig = sub.add_parser(
        "figures", help="execute every chapter notebook and regenerate the figures"
    )
    fig.add_argument(
        "--profile", choices=PROFILES, default="quick", help="run budget (default quick)"
    )
    fig.add_argument(
        "--only", nargs="+", metavar="SLUG", help="only the notebooks making these figures"
    )
    fig.add_argument(
        "--keep-going", action="store_true", help="run the other notebooks after a failure"
    )
    fig.add_argument(
        "--seed", type=int, default=None, help="override each notebook's SEED parameter"
    )
    fig.add_argument("--list", action="store_true", help="print every figure slug, one per line")
    fig.add_argument(
        "--quiet", action="store_true",
        help="no progress bars (cells of each chapter, its training runs), one line per chapter",
    )  # fmt: skip
    fig.add_argument(
        "--workers", type=int, default=None,
        help="runs trained side by side in every grid (default: each chapter's profile's; "
        "$THESIS_RL_WORKERS)",
    )  # fmt: skip
    _add_executor_arguments(fig)
    fig.set_defaults(func=_figures)
    car = sub.add_parser(
        "car",
        help="train a variant of the Car recipe over seeds and score it against chapter 04's targets",
        description="Train the chapter's Car runs for some cases and agents with settings changed "
        "(--set for the agent's DDACVaRConfig, --run-set for the run's CarRunConfig), reuse "
        "finished runs, and print each final policy and the reproduction targets. Example: "
        "thesis-rl car --case draft:1 --set search_candidates=16 critic_features=64",
    )
    car.add_argument(
        "--profile", choices=PROFILES, default="quick", help="run budget (default quick)"
    )
    car.add_argument(
        "--case", nargs="+", default=["draft:0.2"], metavar="PRESET:P",
        help="cases, e.g. draft:1 draft:0.2 final:0.2 (default draft:0.2)",
    )  # fmt: skip
    car.add_argument(
        "--agent", nargs="+", choices=("Mean", "CVaR"), default=None,
        help="agents (default both; the CVaR agent with --objective static)",
    )  # fmt: skip
    car.add_argument("--seeds", default=None, help="e.g. 0-4 or 0,2 (default: the profile's)")
    car.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="DDACVaRConfig fields"
    )
    car.add_argument(
        "--run-set", nargs="*", default=[], metavar="KEY=VALUE", help="CarRunConfig fields"
    )
    car.add_argument(
        "--steps", type=int, default=None,
        help="environment steps per run, warm-up included (default: the profile's)",
    )  # fmt: skip
    car.add_argument(
        "--objective", choices=("thesis", "static"), default="thesis",
        help="the thesis's state-wise CVaR actor, or the static-CVaR agent on the augmented state",
    )  # fmt: skip
    car.add_argument(
        "--selection", choices=("final", "best", "both"), default="both",
        help="which policies to list: the final ones, the thesis's selected checkpoints, or both",
    )  # fmt: skip
    car.add_argument("--workers", type=int, default=2, help="runs trained side by side")
    car.add_argument(
        "--runs", default=None, help="run cache folder (default: the chapter's, runs/)"
    )
    car.add_argument("--out", default=None, help="also write the results as JSON here")
    _add_executor_arguments(car)
    car.add_argument(
        "--detach", action="store_true",
        help="submitit: submit the grid's job array and exit (no results yet); the same command "
        "run again reuses the runs the jobs finished and waits for the others "
        "($THESIS_RL_SUBMITIT_DETACH=1)",
    )  # fmt: skip
    car.set_defaults(func=_car)
    book = sub.add_parser(
        "book",
        help="build the HTML book from the chapters that `thesis-rl figures` executed",
        description="Build a static HTML site from the executed chapters of a profile (written by "
        "`thesis-rl figures --profile P` into build/notebooks/P/), without executing anything. "
        "The last line printed is the path of the book's index.html.",
    )
    book.add_argument(
        "--profile",
        choices=PROFILES,
        default="quick",
        help="which executed chapters (default quick)",
    )
    book.add_argument(
        "--out", default=None, help="the site's folder (default build/book/PROFILE/html)"
    )
    book.set_defaults(func=_book)
    dataset = sub.add_parser("dataset", help="offline datasets made here")
    dataset_sub = dataset.add_subparsers(dest="dataset_command", required=True)
    gen = dataset_sub.add_parser(
        "generate",
        help="train the SAC behaviour agent on HalfCheetah-v5 and roll it out into a Minari dataset",
        description="Make the offline chapter's 'medium' HalfCheetah dataset as D4RL made its own: "
        "train (or reuse) the SAC behaviour run until the return of its sampled actions reaches "
        "normalised scores 38-42, roll it out with actions sampled from the policy, and store a "
        "Minari dataset (reused when its settings match).",
    )
    gen.add_argument(
        "--profile", choices=PROFILES, default="quick",
        help="dataset size: smoke (seconds, meaningless), quick (200,000 transitions, default), "
        "full (1M, like D4RL)",
    )  # fmt: skip
    gen.add_argument("--seed", type=int, default=0, help="seed of the behaviour run and rollout")
    gen.add_argument("--datasets", default=None, help="dataset folder (default: datasets/)")
    gen.add_argument("--runs", default=None, help="run cache folder (default: runs/)")
    _add_executor_arguments(gen, with_compile=False)
    gen.set_defaults(func=_dataset_generate)
    info = dataset_sub.add_parser(
        "info",
        help="report a dataset as D4RL does: a D4RL HDF5 file or a local Minari dataset id",
    )
    info.add_argument("source", help="path of a D4RL .hdf5 file, or a Minari dataset id")
    info.add_argument(
        "--speed-limit", type=float, default=4.0, help="forward velocity counted as speeding"
    )
    info.set_defaults(func=_dataset_info)
    runs = sub.add_parser("runs", help="the run cache: list, show and export the training runs")
    runs_sub = runs.add_subparsers(dest="runs_command", required=True)
    where = argparse.ArgumentParser(add_help=False)
    where.add_argument(
        "--profile",
        choices=PROFILES,
        default=None,
        help="smoke: build/runs; quick and full share runs/ (the default, or $THESIS_RL_RUNS)",
    )
    where.add_argument("--root", default=None, help="another run folder to read")
    listing = runs_sub.add_parser(
        "list", parents=[where], help="every cached run: kind, hash, status, train seconds"
    )
    listing.add_argument("--kind", default=None, help="only this kind (car, offline-bc, ...)")
    listing.set_defaults(func=_runs_list)
    show = runs_sub.add_parser(
        "show", parents=[where], help="one run's config, summary and last record"
    )
    show.add_argument("run", help="the run's folder name, hash, or a unique prefix of either")
    show.set_defaults(func=_runs_show)
    export = runs_sub.add_parser(
        "export",
        parents=[where],
        help="write runs' curves as TensorBoard event files (<run>/tensorboard/) or metrics.csv",
    )
    export.add_argument("run", nargs="*", help="runs to export (default: all, or all of --kind)")
    export.add_argument("--kind", default=None, help="only runs of this kind")
    export.add_argument("--format", choices=("tensorboard", "csv"), default="tensorboard")
    export.set_defaults(func=_runs_export)
    readme = sub.add_parser(
        "readme",
        help="rewrite the README's results table from results/car.json and results/halfcheetah.json",
    )
    readme.add_argument(
        "--check", action="store_true", help="only check: exit 1 when the README's table is stale"
    )
    readme.set_defaults(func=_readme)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``thesis-rl`` console script."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
