"""The ``flotilla`` command line.

Errors a user can cause (bad scenario keys or values, unknown names, bad options,
output paths that cannot be written) print one line ``flotilla: error: ...`` on
stderr and exit with status 2. Output folders are written whole or not at all
(:mod:`flotilla.fsio`): an existing flotilla folder at ``--out`` is replaced whole,
any other existing folder is refused.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from flotilla._entry import Interrupts, interrupted
from flotilla.errors import FlotillaError, ScenarioError

if TYPE_CHECKING:
    from flotilla.live import LiveServer
    from flotilla.sim.observer import Observer


def _cmd_list(args: argparse.Namespace) -> int:
    from flotilla import scenario

    names = scenario.builtin_names()
    width = max(len(n) for n in names)
    for n in names:
        desc = scenario.read_dict(n).get("description", "")
        print(f"{n:<{width}}  {desc}")
    return 0


def _default_out(name: str, suffix: str = "") -> Path:
    """``out/<name><suffix>`` with the name slugged (a scenario name cannot leave ``out/``)."""
    from flotilla.fsio import slug

    return Path("out") / f"{slug(name)}{suffix}"


def _at_least(value: int | None, low: int, flag: str) -> None:
    if value is not None and value < low:
        raise ScenarioError(flag, f"must be at least {low}, got {value}")


def _cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from flotilla import metrics, scenario
    from flotilla.build import build
    from flotilla.runio import run_folder, write_run

    sc = scenario.load(args.scenario, args.set, args.seed, allow_large=args.allow_large)
    out = Path(args.out) if args.out else _default_out(sc.name)
    with run_folder(out) as tmp:  # checks --out before the run; renamed into place whole at the end
        run = build(sc)
        n = run.simulator.n_updates
        observer, live = _watch(args, sc, run.simulator)
        try:
            with tqdm(total=n, desc=sc.name, unit="update", disable=args.quiet or n < 200) as bar:
                result = run.simulator.run(lambda k, total: bar.update(1), observer=observer)
        finally:
            if live is not None:
                live.close()
        if live is not None and not args.quiet:
            print(live.summary(), file=sys.stderr)
        m = metrics.compute(result)
        write_run(tmp, sc, result, m, figures=not args.no_figures)
    _print_outcome(args, m, len(sc.vehicles), RUN_KEYS)
    if not args.quiet:
        print(f"wrote {out}/")
    return 0


#: the metrics ``flotilla run --json`` prints (``--json`` of ``agents``: ``AGENTS_KEYS``)
RUN_KEYS = (
    "formation_error_final", "formation_error_rms", "place_error_final", "place_error_max", "string_gain",
    "min_pair_distance", "collisions", "unfinished", "deadlocks", "livelocks", "cost_mean", "fallbacks",
    "compat_violations",
)
AGENTS_KEYS = ("formation_error_final", "formation_error_rms", "cost_mean", "fallbacks", "stopped_at")


def _print_outcome(args: argparse.Namespace, m: dict[str, Any], vehicles: int, keys: tuple[str, ...]) -> None:
    """The readout (:mod:`flotilla.readout`) or, with ``--json``, the chosen metrics as JSON; then the warnings."""
    if not args.quiet:
        if args.json:
            print(json.dumps({k: m[k] for k in keys if k in m}, indent=1))
        else:
            from flotilla import readout

            for line in readout.lines(m, vehicles):
                print(line)
    _print_warnings(m)


def _print_warnings(m: dict[str, Any]) -> None:
    """A run's warnings (``metrics["warnings"]``, :mod:`flotilla.warn`), one line each on stderr."""
    from flotilla import warn

    for line in warn.lines(m.get("warnings") or []):
        print(line, file=sys.stderr)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from flotilla import scenario
    from flotilla.analyze import summary_lines, write_string_analysis

    if args.what != "string":
        raise ScenarioError("analyze", f"unknown analysis {args.what!r} (choose from string)")
    sc = scenario.load(args.scenario, args.set, None)
    out = Path(args.out) if args.out else Path("out") / f"{sc.name}-string"
    js, png = write_string_analysis(sc, out)
    if not args.quiet:
        for line in summary_lines(json.loads(js.read_text())):
            print(line)
        print(f"wrote {js} and {png}")
    return 0


def _watch(args: argparse.Namespace, sc: Any, sim: Any) -> tuple[Observer | None, LiveServer | None]:
    """The observer of ``--live`` / ``--realtime`` (and the live server, to close), or None."""
    from flotilla.sim.observer import Pacer

    if args.live is None:
        return (Pacer() if args.realtime else None), None
    from flotilla.live import LiveServer, scenario_obstacles

    live = LiveServer(args.live_host, args.live, realtime=args.realtime, obstacles=scenario_obstacles(sc))
    print(f"live: {live.url} (Foxglove: Open connection > Foxglove WebSocket)", file=sys.stderr, flush=True)
    live.advertise(sim)
    if args.live_wait:
        if not live.wait_for_client(args.live_wait):
            print(f"live: no client after {args.live_wait:g} s; running anyway", file=sys.stderr)
    return live, live


def _live_port(value: str) -> int:
    """``--live [PORT]``: a TCP port, 0 for a free one."""
    try:
        port = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {value!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {port}")
    return port


def _live_options(sp: argparse.ArgumentParser) -> None:
    g = sp.add_argument_group("live view (Foxglove WebSocket, see docs/live.md)")
    g.add_argument("--live", nargs="?", const=8765, type=_live_port, metavar="PORT", help="stream the run to Foxglove on PORT (default 8765; 0: a free port, printed)")
    g.add_argument("--live-host", dest="live_host", default="127.0.0.1", help="address the live server listens on (default loopback only)")
    g.add_argument("--live-wait", dest="live_wait", type=float, default=0.0, metavar="S", help="wait up to S s for a client to subscribe before the run starts")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from flotilla import reproduce

    if args.paper not in reproduce.PAPERS:
        raise ScenarioError(
            "paper", f"unknown paper {args.paper!r} (choose from {', '.join(reproduce.PAPERS)})"
        )
    _at_least(args.seeds, 1, "--seeds")
    mod = reproduce.get(args.paper)
    out = Path(args.out) if args.out else Path("out") / args.paper
    kwargs: dict[str, Any] = {}
    if args.seeds is not None:
        kwargs["seeds"] = args.seeds
    if args.sizes is not None:
        import inspect

        if "sizes" not in inspect.signature(mod.reproduce).parameters:
            raise ScenarioError("--sizes", f"{args.paper} takes no fleet sizes")
        try:
            sizes = tuple(int(x) for x in args.sizes.split(","))
        except ValueError:
            raise ScenarioError("--sizes", f"must be comma-separated integers, got {args.sizes!r}") from None
        for n in sizes:
            _at_least(n, 2, "--sizes")
        kwargs["sizes"] = sizes
    # atomic (reproduce.common.reproduction): renamed into place whole at the end
    report = Path(mod.reproduce(out, progress=not args.quiet, **kwargs))
    from flotilla.readout import reproduction_table
    from flotilla.reproduce.common import warning_summary

    for line in reproduction_table(report.parent):
        print(line)
    for line in warning_summary(report.parent):
        print(line, file=sys.stderr)
    print(f"report: {report}")
    return 0


def _fault_overrides(args: argparse.Namespace) -> list[str]:
    """``--loss`` and friends of ``flotilla agents`` as ``--set`` overrides of ``[network]``."""
    out = []
    for flag in ("delay", "jitter", "loss", "duplicate", "reorder", "reorder_delay"):
        value = getattr(args, flag, None)
        if value is not None:
            out.append(f"network.{flag}={value!r}")
    outages = []
    for item in getattr(args, "kill", None) or []:
        vehicle, sep, when = item.rpartition("@")
        start, _, end = when.partition(":")
        try:
            t0 = float(start)
            t1 = float(end) if end else None
        except ValueError:
            raise ScenarioError("--kill", f"expected VEHICLE@START[:RESTART], got {item!r}") from None
        if not sep or not vehicle:
            raise ScenarioError("--kill", f"expected VEHICLE@START[:RESTART], got {item!r}")
        entry = f'{{vehicle = {json.dumps(vehicle)}, start = {t0!r}' + (
            f", end = {t1!r}}}" if t1 is not None else "}"
        )
        outages.append(entry)
    if outages:
        out.append(f"network.outages=[{', '.join(outages)}]")
    return out


def _cmd_agents(args: argparse.Namespace) -> int:
    from flotilla import scenario
    from flotilla.runtime.launcher import AgentOptions, run_agents, summary

    sc = scenario.load(args.scenario, [*args.set, *_fault_overrides(args)], args.seed)
    if args.schedule:
        sc = scenario.load(args.scenario, [*args.set, *_fault_overrides(args), f"sim.schedule={args.schedule}"], args.seed)
    out = Path(args.out) if args.out else _default_out(sc.name, "-agents")
    from flotilla.fsio import check_target

    check_target(out, "--out", "folder")
    for flag, value in (("--deadline", args.deadline), ("--start-timeout", args.start_timeout), ("--stall-after", args.stall_after)):
        if value is not None and not 0 < value < 1e6:
            raise ScenarioError(flag, f"must be a positive number of seconds, got {value}")
    from flotilla.runtime.transport import host_problem

    for flag, host in (("--host", args.host), ("--live-host", args.live_host if args.live is not None else None)):
        problem = None if host is None else host_problem(host)
        if problem:
            raise ScenarioError(flag, problem)
    if args.port_base is not None and not 1 <= args.port_base <= 65535 - len(sc.vehicles):
        raise ScenarioError("--port-base", f"must leave a port for the plant and each agent within 1..65535, got {args.port_base}")
    options = AgentOptions(
        host=args.host,
        port_base=args.port_base,
        deadline=args.deadline,
        start_timeout=args.start_timeout,
        run_id=args.run_id,
        realtime=args.realtime,
        figures=not args.no_figures,
        progress=not args.quiet,
        insecure=args.insecure,
        respawn=args.respawn,
        live=_agents_live(args),
        stall_after=args.stall_after,
    )
    code = run_agents(sc, out, options)
    if code not in (0, 130):
        raise FlotillaError(f"the plant process failed (status {code}); see {out}/runtime/logs/")
    if (out / "metrics.json").exists():
        # the same readout and checks as flotilla run, on the plant's metrics
        _print_outcome(args, summary(out), len(sc.vehicles), AGENTS_KEYS)
        if not args.quiet:
            print(f"wrote {out}/")
    return code


def _agents_live(args: argparse.Namespace) -> dict[str, str]:
    """``--live`` of ``flotilla agents``: what the plant process is asked to serve (port 0 chosen here)."""
    if args.live is None:
        return {}
    from flotilla.runtime.transport import free_ports

    port = args.live or free_ports(1, args.live_host)[0]
    host = f"[{args.live_host}]" if ":" in args.live_host else args.live_host
    print(f"live: ws://{host}:{port} (Foxglove: Open connection > Foxglove WebSocket)", file=sys.stderr, flush=True)
    return {"live": f"{host}:{port}", "live_wait": str(args.live_wait or "")}


def _cmd_sweep(args: argparse.Namespace) -> int:
    from flotilla import scenario, sweep

    _at_least(args.seeds, 1, "--seeds")
    _at_least(args.workers, 1, "--workers")
    grid = sweep.parse_grid(args.grid)
    sc = scenario.load(args.scenario, args.set, allow_large=args.allow_large)
    all_jobs = sweep.jobs(args.scenario, grid, args.seeds, base=args.set, allow_large=args.allow_large)
    out = Path(args.out) if args.out else _default_out(sc.name, "-sweep")
    try:
        table = sweep.run_sweep(
            all_jobs,
            out,
            executor=args.executor,
            workers=args.workers,
            ray_address=args.ray_address,
            progress=not args.quiet,
            figure=not args.no_figures,
            show=_show(args.show),
        )
    except KeyboardInterrupt:
        print(f"flotilla: interrupted; finished runs are kept in {out}/runs/ (rerun to resume)", file=sys.stderr)
        return 130
    for line in sweep.warning_summary(all_jobs, out):
        print(line, file=sys.stderr)
    if not args.quiet:
        print((out / "results.md").read_text(), end="")
        print(f"{len(all_jobs)} runs; wrote {table} and {out / 'results.md'}")
    return 0


def _show(text: str | None) -> list[str] | None:
    """``--show key,key``: metric names (results.csv's columns)."""
    if text is None:
        return None
    keys = [k.strip() for k in text.split(",") if k.strip()]
    if not keys:
        raise ScenarioError("--show", f"must name metrics separated by commas, got {text!r}")
    return keys


def _cmd_bench(args: argparse.Namespace) -> int:
    from flotilla import bench
    from flotilla.fsio import OutputFolder, check_target, kind_of

    suites = list(args.suite) or None
    known = bench.suites()
    for name in args.suite:
        if name not in known:
            raise ScenarioError(
                "suite", f"unknown suite {name!r} (choose from {', '.join(known)})"
            )
    if args.json:
        check_target(args.json, "--json", "file")
    if args.out:  # checked before the benchmarks run
        check_target(args.out, "--out", "folder")
        if Path(args.out).exists() and kind_of(args.out) not in ("bench", "empty"):
            raise ScenarioError("--out", f"{args.out!r} exists and is not a flotilla bench folder; it is never written into")
    by_suite = bench.run_suites(suites, quick=args.quick, progress=not args.quiet)
    records = [r for rs in by_suite.values() for r in rs]
    print(bench.grouped_table(by_suite))
    if args.json:
        bench.write_records(args.json, records)
        print(f"wrote {args.json}")
    if args.out:
        with OutputFolder(args.out, kind="bench") as tmp:
            written = bench.write_report(records, tmp)
        print(f"wrote {', '.join(str(Path(args.out) / p.relative_to(tmp)) for p in written)}")
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    import math

    from flotilla.fsio import check_target
    from flotilla.viz.animate import animate

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
        if not (64 <= w <= 7680 and 64 <= h <= 4320):
            raise ValueError
    except ValueError:
        raise FlotillaError(f"--size must be WIDTHxHEIGHT, from 64x64 to 7680x4320 pixels, got {args.size!r}") from None
    if not (0 < args.fps <= 240 and math.isfinite(args.fps)):
        raise ScenarioError("--fps", f"must be in (0, 240] frames per second, got {args.fps}")
    if not (args.speed > 0 and math.isfinite(args.speed)):
        raise ScenarioError("--speed", f"must be a positive number, got {args.speed}")
    if not 1 <= args.dpi <= 1200:
        raise ScenarioError("--dpi", f"must be within [1, 1200], got {args.dpi}")
    _at_least(args.max_frames, 1, "--max-frames")
    if args.at is not None and not math.isfinite(args.at):
        raise ScenarioError("--at", f"must be a time within the run, got {args.at}")
    if not Path(args.run_dir).is_dir():
        raise ScenarioError("RUN_DIR", f"{args.run_dir!r} is not a folder")
    if args.out:
        check_target(args.out, "--out", "file")
    a = animate(
        args.run_dir, args.out, fps=args.fps, speed=args.speed, max_frames=args.max_frames,
        width=w, height=h, dpi=args.dpi, at=args.at, progress=not args.quiet,
    )  # fmt: skip
    if not args.quiet:
        if a.note:
            print(f"note: {a.note}")
        what = "1 frame" if a.format == "png" else f"{a.frames} frames at {a.fps:g} fps, {a.speed:.3g}x real time"
        print(f"wrote {a.path} ({what})")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from flotilla.export import export_mcap, export_ros2
    from flotilla.fsio import check_target

    if not args.mcap and not args.ros2:
        raise FlotillaError("flotilla export needs --mcap FILE and/or --ros2 DIR")
    if not Path(args.run_dir).is_dir():
        raise ScenarioError("RUN_DIR", f"{args.run_dir!r} is not a folder")
    if args.mcap:
        check_target(args.mcap, "--mcap", "file")
    if args.ros2:
        check_target(args.ros2, "--ros2", "folder")
    done = []
    if args.mcap:
        done.append(export_mcap(args.run_dir, args.mcap, rate=args.rate))
    if args.ros2:
        done.append(export_ros2(args.run_dir, args.ros2, rate=args.rate))
    if not args.quiet:
        for e in done:
            for topic, n in e.counts.items():
                print(f"{topic:<28} {e.schemas[topic]:<36} {n:>7}")
            print(f"wrote {e.path} ({e.messages} messages)")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, like every other flotilla error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"flotilla: error: {self.prog.removeprefix('flotilla ') or 'flotilla'}: {message} (see --help)\n")


def parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    p = _Parser(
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
    sp.add_argument("--allow-large", dest="allow_large", action="store_true", help=_ALLOW_LARGE)
    sp.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    sp.add_argument("--json", action="store_true", help="print the headline metrics as JSON instead of the readout")
    sp.add_argument("--realtime", action="store_true", help="pace simulated time to wall time (for watching)")
    _live_options(sp)
    sp.set_defaults(func=_cmd_run)

    sp = sub.add_parser(
        "analyze",
        help="analyze a scenario (string stability of DRHC chains)",
        description=(
            "string: the closed-loop map from a leader's link error to its follower's under the "
            "scenario's unconstrained DRHC law, for its scheme and the alternatives; writes "
            "string.json and string.png."
        ),
    )
    sp.add_argument("what", choices=["string"], help="the analysis")
    sp.add_argument("scenario", help="built-in scenario name or path to a TOML file")
    sp.add_argument("--out", help="output folder (default out/<scenario name>-string)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    sp.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    sp.set_defaults(func=_cmd_analyze)

    sp = sub.add_parser(
        "reproduce",
        help="reproduce a seed paper",
        description="Run a paper's experiments and write report.md, summary.json and figures.",
    )
    sp.add_argument("paper", help="paper key, e.g. wang2011")
    sp.add_argument("--out", help="output folder (default out/<paper>)")
    sp.add_argument("--seeds", type=int, help="noise seeds where the paper averages over noise")
    sp.add_argument("--sizes", metavar="N,N,...", help="fleet sizes, for studies that take them (swap: 10,25,100,1000; transitions: 10,100,1000)")
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_reproduce)

    sp = sub.add_parser(
        "bench",
        help="run benchmarks",
        description="Run benchmark suites; print a table, optionally write JSON records.",
    )
    sp.add_argument("suite", nargs="*", help="suite names (default: all)")
    sp.add_argument("--quick", action="store_true", help="short version of every suite")
    sp.add_argument("--json", metavar="FILE", help="write the records as JSON")
    sp.add_argument("--out", metavar="DIR", help="write bench.json, bench.md and (with scale records) scale.png")
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_bench)

    sp = sub.add_parser(
        "agents",
        help="run a scenario as separate processes over Zenoh",
        description=(
            "Run a scenario with one process per vehicle controller and one plant process, "
            "Zenoh peers on loopback (explicit endpoints, no scouting). Ctrl-C stops every "
            "process and still writes the results of what ran."
        ),
    )
    sp.add_argument("scenario", help="built-in scenario name or path to a TOML file")
    sp.add_argument("--out", help="output folder (default out/<scenario name>-agents)")
    sp.add_argument("--seed", type=int, help="random seed (replaces the scenario's `seed`)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    sp.add_argument("--schedule", choices=["synchronous", "sequential"], help="replaces sim.schedule")
    g = sp.add_argument_group("faults (replace the scenario's [network] keys)")
    g.add_argument("--delay", type=float, help="fixed message delay, s")
    g.add_argument("--jitter", type=float, help="random extra delay, uniform on [0, JITTER), s")
    g.add_argument("--loss", type=float, help="message loss probability per link")
    g.add_argument("--duplicate", type=float, help="probability of a duplicated message")
    g.add_argument("--reorder", type=float, help="probability that a message is held back")
    g.add_argument("--reorder-delay", dest="reorder_delay", type=float, help="how long, s (default δ)")
    g.add_argument("--kill", action="append", metavar="VEHICLE@T[:T_RESTART]", help="kill a vehicle's process at T, restart it at T_RESTART (repeatable)")
    g = sp.add_argument_group("runtime")
    g.add_argument("--deadline", type=float, default=5.0, help="per-update deadline, s of wall time (default 5)")
    g.add_argument("--start-timeout", dest="start_timeout", type=float, help="readiness barrier, s (default 60 + 1 per agent)")
    g.add_argument("--host", default="127.0.0.1", help="address every process listens on (default loopback only)")
    g.add_argument("--port-base", dest="port_base", type=int, help="plant on PORT_BASE, agents on the next ports (default: free ports)")
    g.add_argument("--run-id", dest="run_id", help="run id in the key space (default random)")
    g.add_argument("--realtime", action="store_true", help="pace updates at δ of wall time")
    g.add_argument("--insecure", action="store_true", help="plain TCP links, no certificates or access control (debugging; messages are still signed)")
    g.add_argument("--respawn", action="store_true", help="restart an agent process that dies unasked")
    g.add_argument("--stall-after", dest="stall_after", type=float, metavar="S", help="an agent whose heartbeats stop for S s of wall time is stalled: not waited for, its updates down (default δ, at least 0.1)")
    sp.add_argument("--no-figures", action="store_true", help="do not draw the PNG figures")
    sp.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    sp.add_argument("--json", action="store_true", help="print the headline metrics as JSON instead of the readout")
    _live_options(sp)
    sp.set_defaults(func=_cmd_agents)

    sp = sub.add_parser(
        "sweep",
        help="run a parameter sweep (process pool or Ray)",
        description=(
            "Run a scenario over the Cartesian product of --grid values times --seeds; write "
            "runs/<id>.json per run, results.csv (one row per run) and summary.png. Finished "
            "runs are skipped on rerun, so an interrupted sweep resumes where it stopped."
        ),
    )
    sp.add_argument("scenario", help="built-in scenario name or path to a TOML file")
    sp.add_argument("--grid", action="append", default=[], required=True, metavar="KEY=V1,V2,...", help="a scenario key and its values (repeatable; values are TOML)")
    sp.add_argument("--seeds", type=int, help="seeds 0..N-1 for every grid point (default: the scenario's seed)")
    sp.add_argument("--show", metavar="KEY,KEY", help="metrics of the grid table (results.md; default: the family's headline metrics)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key for every run (repeatable)")
    sp.add_argument("--executor", choices=["local", "ray"], default="local", help="process pool on this machine (default) or Ray")
    sp.add_argument("--workers", type=int, help="local pool size (default: every core); CPUs of a local Ray")
    sp.add_argument("--ray-address", dest="ray_address", help="Ray cluster address, as ray.init(address=...) (default: a local Ray)")
    sp.add_argument("--out", help="sweep folder (default out/<scenario name>-sweep)")
    sp.add_argument("--no-figures", action="store_true", help="do not draw summary.png")
    sp.add_argument("--allow-large", dest="allow_large", action="store_true", help=_ALLOW_LARGE)
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_sweep)

    sp = sub.add_parser(
        "animate",
        help="animate a run folder (MP4, GIF or one PNG frame)",
        description=(
            "Top-down animation of a run folder: vehicles, formation links, obstacles, each "
            "vehicle's predicted horizon and a time stamp. MP4 through the ffmpeg of "
            "imageio-ffmpeg (a GIF when it is missing); .gif for a GIF; .png for one frame (--at)."
        ),
    )
    sp.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by flotilla run (or agents, reproduce)")
    sp.add_argument("--out", metavar="FILE", help="FILE.mp4, FILE.gif or FILE.png (default RUN_DIR/animation.mp4)")
    sp.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    sp.add_argument("--speed", type=float, default=1.0, help="simulated seconds per second of video (default 1; raised to keep --max-frames)")
    sp.add_argument("--max-frames", dest="max_frames", type=int, help="at most this many frames (default 1000 for MP4, 300 for GIF)")
    sp.add_argument("--size", default="960x720", help="frame size WIDTHxHEIGHT in pixels (default 960x720)")
    sp.add_argument("--dpi", type=int, default=120, help="dots per inch: larger draws bigger text (default 120)")
    sp.add_argument("--at", type=float, help="time of the frame of a .png, s (default: the end)")
    sp.add_argument("-q", "--quiet", action="store_true", help="no progress bar, print nothing")
    sp.set_defaults(func=_cmd_animate)

    sp = sub.add_parser(
        "export",
        help="export a run folder (MCAP for Foxglove, rosbag2 for ROS 2)",
        description=(
            "Write a run folder's poses, plans (predicted horizons), obstacles and formation "
            "links to an MCAP file with Foxglove's schemas (the topics of --live), and/or a "
            "rosbag2 folder of standard ROS 2 messages that `ros2 bag play` replays."
        ),
    )
    sp.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by flotilla run (or agents, reproduce)")
    sp.add_argument("--mcap", metavar="FILE", help="the MCAP file to write (Foxglove schemas)")
    sp.add_argument("--ros2", metavar="DIR", help="the rosbag2 folder to write (metadata.yaml + MCAP, CDR)")
    sp.add_argument("--rate", type=float, help="at most this many log times per simulated second, Hz (default: every log time)")
    sp.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    sp.set_defaults(func=_cmd_export)
    return p


_ALLOW_LARGE = "run even when the memory estimate is over half this machine's memory"


def _terminated(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)  # unwinds like Ctrl-C: temporary folders are removed


def main(argv: list[str] | None = None) -> int:
    """The ``flotilla`` command, from Python: :func:`flotilla._entry.main` (the console script)."""
    from flotilla._entry import main as entry

    return entry(argv)


def run(argv: list[str] | None, interrupts: Interrupts) -> int:
    """The command, with the SIGINT handler :mod:`flotilla._entry` installed (counting into ``interrupts``)."""
    return _main(argv, interrupts)


def _main(argv: list[str] | None, interrupts: Interrupts) -> int:
    previous = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)
    try:
        args = parser().parse_args(argv)
        code: int = args.func(args)
        if interrupts.count and code != 130:  # a Ctrl-C the interpreter swallowed
            raise KeyboardInterrupt
    except (ScenarioError, FlotillaError) as exc:
        print(f"flotilla: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return interrupted()
    except MemoryError:
        print("flotilla: error: out of memory (make the run smaller: vehicles, duration, horizon)", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system said no (disk full, permissions changed mid-run...)
        if interrupts.count:
            return interrupted()
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"flotilla: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except Exception:
        if interrupts.count:  # a failure that a swallowed Ctrl-C caused (a module left half imported...)
            return interrupted()
        raise
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
