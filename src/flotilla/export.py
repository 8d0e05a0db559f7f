"""Export a saved run for robotics tools: MCAP for Foxglove, a rosbag2 folder for ROS 2.

``flotilla export RUN_DIR --mcap FILE`` writes the run on the topics of
:mod:`flotilla.viz.topics` (Foxglove's well-known schemas, protobuf-encoded by the
``foxglove-sdk`` MCAP writer; the same topics the live server of ``flotilla run
--live`` streams). ``flotilla export RUN_DIR --ros2 DIR`` writes a rosbag2 folder of
standard ROS 2 messages (:mod:`flotilla.viz.ros2`) that ``ros2 bag play`` replays.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from flotilla.errors import FlotillaError
from flotilla.fsio import fsync_dir, publish, seal_tree
from flotilla.sim.result import Result
from flotilla.viz.ros2 import write_bag
from flotilla.viz.topics import FoxgloveTopics, Layout, log_result, result_rows


@dataclass(frozen=True)
class Export:
    """What :func:`export_mcap` or :func:`export_ros2` wrote.

    Attributes
    ----------
    path : Path
        The MCAP file, or the rosbag2 folder.
    counts : dict of str to int
        Messages per topic.
    schemas : dict of str to str
        Schema (message type) name per topic.
    """

    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        """All messages written."""
        return sum(self.counts.values())


def _load(directory: str | Path, rate: float | None) -> tuple[Path, Result]:
    d = Path(directory)
    if not (d / "result.json").is_file() or not (d / "result.npz").is_file():
        raise FlotillaError(f"{d} is not a run folder (no result.json / result.npz)")
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise FlotillaError(f"--rate must be a positive number of Hz, got {rate}")
    return d, Result.load(d)


def export_mcap(directory: str | Path, out: str | Path, rate: float | None = None) -> Export:
    """Write a run folder's poses, plans, stats, obstacles and formation links to an MCAP file.

    Parameters
    ----------
    directory : str or Path
        A run folder (anything :meth:`Result.load <flotilla.sim.result.Result.load>` reads).
    out : str or Path
        The ``.mcap`` file (written under a temporary name, then renamed).
    rate : float, optional
        Export at most this many log times per second of simulated time, Hz
        (default: every log time). Plans and stats: every update.

    Returns
    -------
    Export
    """
    d, r = _load(directory, rate)
    try:
        import foxglove
    except ImportError as exc:  # pragma: no cover - the test extra installs it
        raise FlotillaError(
            f"flotilla export --mcap needs the foxglove extra (pip install 'flotilla[foxglove]'): {exc}"
        ) from None
    layout = Layout.of_result(r, d)
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    os.close(fd)
    try:
        ctx = foxglove.Context()
        with foxglove.open_mcap(tmp, allow_overwrite=True, context=ctx) as writer:
            writer.write_metadata("flotilla", layout.meta)
            topics = FoxgloveTopics(layout, ctx)
            log_result(topics, r, result_rows(r.times, rate))
            schemas = topics.channels()
        publish(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    counts = dict(topics.counts)
    return Export(target, counts, {t: schemas[t] for t in counts})


def export_ros2(directory: str | Path, out: str | Path, rate: float | None = None) -> Export:
    """Write a run folder as a rosbag2 folder (``metadata.yaml`` + one MCAP file).

    Parameters
    ----------
    directory : str or Path
        A run folder.
    out : str or Path
        The bag folder; must not exist yet, or be empty (written under a temporary
        name next to it, then renamed).
    rate : float, optional
        At most this many log times per second of simulated time, Hz (default: every one).

    Returns
    -------
    Export
        ``path`` is the folder; ``schemas`` the ROS 2 message type of each topic.
    """
    d, r = _load(directory, rate)
    try:
        import mcap_ros2.writer  # noqa: F401
    except ImportError as exc:  # pragma: no cover - the test extra installs it
        raise FlotillaError(
            f"flotilla export --ros2 needs the ros2 extra (pip install 'flotilla[ros2]'): {exc}"
        ) from None
    target = Path(out)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        raise FlotillaError(f"--ros2 {target} exists and is not an empty folder")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        counts, types = write_bag(
            tmp, target.name, Layout.of_result(r, d), r, result_rows(r.times, rate)
        )
        seal_tree(tmp)  # fsync every file and the folder, modes from the umask (mkdtemp made it private)
        if target.exists():
            target.rmdir()
        os.replace(tmp, target)
        fsync_dir(target.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return Export(target, counts, types)


__all__ = ["Export", "export_mcap", "export_ros2"]
