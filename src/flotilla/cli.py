"""The ``flotilla`` command line.

Errors a user can cause (bad scenario keys or values, unknown names) print one
line ``flotilla: error: ...`` on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flotilla.errors import FlotillaError, ScenarioError


def _cmd_list(args: argparse.Namespace) -> int:
    from flotilla import scenario

    names = scenario.builtin_names()
    width = max(len(n) for n in names)
    for n in names:
        desc = scenario.read_dict(n).get("description", "")
        print(f"{n:<{width}}  {desc}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from flotilla import metrics, scenario
    from flotilla.build import build
    from flotilla.runio import write_run

    sc = scenario.load(args.scenario, args.set, args.seed)
    out = Path(args.out) if args.out else Path("out") / sc.name
    run = build(sc)
    n = run.simulator.n_updates
    with tqdm(total=n, desc=sc.name, unit="update", disable=args.quiet or n < 200) as bar:
        result = run.simulator.run(lambda k, total: bar.update(1))
    m = metrics.compute(result)
    write_run(out, sc, result, m, figures=not args.no_figures)
    if not args.quiet:
        keys = (
            "formation_error_final",
            "formation_error_rms",
            "cost_mean",
            "fallbacks",
            "compat_violations",
        )
        print(json.dumps({k: m[k] for k in keys if k in m}, indent=1))
        print(f"wrote {out}/")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from flotilla import reproduce

    if args.paper not in reproduce.PAPERS:
        raise ScenarioError(
            "paper", f"unknown paper {args.paper!r} (choose from {', '.join(reproduce.PAPERS)})"
        )
    mod = reproduce.get(args.paper)
    out = Path(args.out) if args.out else Path("out") / args.paper
    kwargs = {}
    if args.seeds is not None:
        kwargs["seeds"] = args.seeds
    report = mod.reproduce(out, progress=not args.quiet, **kwargs)
    print(f"report: {report}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from flotilla import bench

    suites = [args.suite] if args.suite else None
    if args.suite and args.suite not in bench.SUITES:
        raise ScenarioError(
            "suite", f"unknown suite {args.suite!r} (choose from {', '.join(bench.SUITES)})"
        )
    records = bench.run(suites, quick=args.quick, progress=not args.quiet)
    print(bench.table(records))
    if args.json:
        bench.write_json(records, args.json)
        print(f"wrote {args.json}")
    return 0


def parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    p = argparse.ArgumentParser(
        prog="flotilla",
        description="Distributed receding-horizon formation control: run scenarios, reproduce papers, benchmark.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser(
        "list", help="list the built-in scenarios", description="List the built-in scenarios."
    )
    sp.set_defaults(func=_cmd_list)

    sp = sub.add_parser(
        "run", help="run a scenario", description="Run a scenario and write its results folder."
    )
    sp.add_argument(
        "scenario", help="built-in scenario name (see `flotilla list`) or path to a TOML file"
    )
    sp.add_argument("--out", help="output folder (default out/<scenario name>)")
    sp.add_argument("--seed", type=int, help="random seed (replaces the scenario's `seed`)")
    sp.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. controller.kappa=20 (repeatable)",
    )
    sp.add_argument("--no-figures", action="store_true", help="do not draw the PNG figures")
    sp.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    sp.set_defaults(func=_cmd_run)

    sp = sub.add_parser(
        "reproduce",
        help="reproduce a seed paper",
        description="Run a paper's experiments and write report.md, summary.json and figures.",
    )
    sp.add_argument("paper", help="paper key, e.g. wang2011")
    sp.add_argument("--out", help="output folder (default out/<paper>)")
    sp.add_argument("--seeds", type=int, help="noise seeds where the paper averages over noise")
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_reproduce)

    sp = sub.add_parser(
        "bench",
        help="run benchmarks",
        description="Run benchmark suites; print a table, optionally write JSON records.",
    )
    sp.add_argument("suite", nargs="?", help="suite name (default: all)")
    sp.add_argument("--quick", action="store_true", help="short version of every suite")
    sp.add_argument("--json", metavar="FILE", help="write the records as JSON")
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flotilla`` console script."""
    args = parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except ScenarioError as exc:
        print(f"flotilla: error: {exc}", file=sys.stderr)
        return 2
    except FlotillaError as exc:
        print(f"flotilla: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flotilla: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
