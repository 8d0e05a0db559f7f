"""Fingerprint every built-in scenario and the quick reproductions, to check that a refactor changes no number.

Runs each scenario of ``flotilla list`` through the CLI (``flotilla run NAME --no-figures -q``) into a temporary
folder and records its ``metrics.json`` plus a SHA-256 of every array in ``result.npz``; runs the reproductions
named in ``REPRODUCTIONS`` and records their ``summary.json``. Timing fields (wall clock, solve times) are stored
but left out of the comparison, and so are the bench records a summary holds whose unit is a unit
of time.

Usage::

    nice -n 10 python scripts/fingerprint.py run OUT.json [--only NAME ...] [--no-reproduce]
    python scripts/fingerprint.py compare BEFORE.json AFTER.json     # exit 1 when any number differs
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Reproductions fast enough to run on every fingerprint (swap and string take far longer; left out).
REPRODUCTIONS = ("wang2011", "elkamel2009", "kamel2015", "fukushima2005", "network")
#: Arrays of result.npz that hold wall-clock measurements, not simulated numbers.
TIMING_ARRAYS = {"solve_times"}
#: Keys (anywhere in a JSON tree) that hold wall-clock measurements.
TIMING_KEY = re.compile(r"(time_ms|solve_time|wall|elapsed|_ms$|_us$|timing|seconds|runtime|per_second|realtime)")
#: Units of bench records ``{"name", "metric", "value", "unit"}`` that are wall-clock measurements.
TIMING_UNITS = {"s", "ms", "us", "ns"}


def _flotilla() -> str:
    return str(Path(sys.executable).with_name("flotilla"))


def scenarios() -> list[str]:
    out = subprocess.run([_flotilla(), "list"], check=True, capture_output=True, text=True).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _digest(npz: Path) -> dict[str, str]:
    with np.load(npz, allow_pickle=False) as data:
        return {
            key: hashlib.sha256(np.ascontiguousarray(data[key]).tobytes() + str(data[key].dtype).encode()).hexdigest()
            for key in sorted(data.files)
            if key not in TIMING_ARRAYS
        }


def run_scenario(name: str, tmp: Path) -> dict[str, Any]:
    out = tmp / "run" / name
    start = time.perf_counter()
    proc = subprocess.run(
        [_flotilla(), "run", name, "--no-figures", "-q", "--out", str(out)], capture_output=True, text=True
    )
    entry: dict[str, Any] = {"wall_s": time.perf_counter() - start, "returncode": proc.returncode}
    if proc.returncode != 0:
        entry["stderr"] = proc.stderr[-2000:]
        return entry
    entry["metrics"] = json.loads((out / "metrics.json").read_text())
    if (out / "result.npz").exists():
        entry["arrays"] = _digest(out / "result.npz")
    return entry


def run_reproduction(paper: str, tmp: Path) -> dict[str, Any]:
    out = tmp / "reproduce" / paper
    start = time.perf_counter()
    proc = subprocess.run([_flotilla(), "reproduce", paper, "-q", "--out", str(out)], capture_output=True, text=True)
    entry: dict[str, Any] = {"wall_s": time.perf_counter() - start, "returncode": proc.returncode}
    if proc.returncode != 0:
        entry["stderr"] = proc.stderr[-2000:]
        return entry
    entry["summary"] = json.loads((out / "summary.json").read_text())
    return entry


def strip_timing(tree: Any) -> Any:
    """The tree without wall-clock fields (keys matching ``TIMING_KEY``) and without ``stderr``."""
    if isinstance(tree, dict):
        return {k: strip_timing(v) for k, v in tree.items() if not TIMING_KEY.search(k) and k != "stderr"}
    if isinstance(tree, list):
        return [strip_timing(v) for v in tree if not _timing_record(v)]
    return tree


def _timing_record(item: Any) -> bool:
    """A bench record of a wall-clock measurement (its unit a unit of time)."""
    return isinstance(item, dict) and "metric" in item and item.get("unit") in TIMING_UNITS


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Every path where ``a`` and ``b`` differ (exact comparison, floats included)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}/{k}: only in before" for k in a.keys() - b.keys()]
        out += [f"{path}/{k}: only in after" for k in b.keys() - a.keys()]
        for k in sorted(a.keys() & b.keys()):
            out += differences(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{path}[{i}]")]
    return [] if a == b or (a != a and b != b) else [f"{path}: {a!r} != {b!r}"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fingerprint the current checkout")
    run.add_argument("out", type=Path)
    run.add_argument("--only", nargs="*", help="scenarios or reproductions to run (default: all)")
    run.add_argument("--no-reproduce", action="store_true", help="skip the reproductions")
    cmp = sub.add_parser("compare", help="compare two fingerprints exactly, timings left out")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = parser.parse_args(argv)

    if args.command == "compare":
        before = strip_timing(json.loads(args.before.read_text()))
        after = strip_timing(json.loads(args.after.read_text()))
        diff = differences(before, after)
        for line in diff:
            print(line)
        count = sum(len(before.get(k, {})) for k in ("scenarios", "reproductions"))
        print(f"{count} entries compared, {len(diff)} differences")
        return 1 if diff else 0

    wanted = set(args.only or [])
    result: dict[str, dict[str, Any]] = {"scenarios": {}, "reproductions": {}}
    with tempfile.TemporaryDirectory(prefix="flotilla-fingerprint-") as tmp_name:
        tmp = Path(tmp_name)
        for name in scenarios():
            if wanted and name not in wanted:
                continue
            result["scenarios"][name] = entry = run_scenario(name, tmp)
            print(f"{name}: rc {entry['returncode']}, {entry['wall_s']:.1f} s", flush=True)
        for paper in () if args.no_reproduce else REPRODUCTIONS:
            if wanted and paper not in wanted:
                continue
            result["reproductions"][paper] = entry = run_reproduction(paper, tmp)
            print(f"reproduce {paper}: rc {entry['returncode']}, {entry['wall_s']:.1f} s", flush=True)
    args.out.write_text(json.dumps(result, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
