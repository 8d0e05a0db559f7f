"""``flotilla export RUN --ros2 DIR``: rosbag2 folders, read back with ``rosbags`` (an independent reader).

One short run of every controller family (and the MuJoCo plant); the bag's message
types, counts and values are checked against the run folder's own arrays.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flotilla import scenario
from flotilla.cli import main
from flotilla.sim.result import Result
from flotilla.viz.animate import run_model

pytest.importorskip("mcap_ros2")
rosbags = pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TYPES = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "pose": "geometry_msgs/msg/PoseStamped",
    "plan": "nav_msgs/msg/Path",
    "/formation/links": "visualization_msgs/msg/MarkerArray",
    "/obstacles": "visualization_msgs/msg/MarkerArray",
}


def _cases() -> dict[str, tuple[str, list[str]]]:
    """One built-in scenario per controller family (type, model, potential fields), shortened."""
    seen: dict[str, tuple[str, list[str]]] = {}
    for n in scenario.builtin_names():
        sc = scenario.load(n)
        c = sc.controller
        if n == "scale" or sc.plant == "mujoco":
            continue
        fam = "-".join(
            [c.type, c.model if c.type == "drhc" else "", "apf" if getattr(c, "apf", None) else ""]
        )
        if fam not in seen:
            dur = min(sc.duration, 10 * sc.controller.update_period)
            seen[fam] = (n, [f"duration={dur!r}"])
    seen["consensus--"] = ("elkamel2009-obstacle", ["duration=1.0"])  # with a circle
    seen["centralized"] = (
        "wang2011-sim1-relative",
        ["duration=1.0", "controller.type=centralized"],
    )
    seen["mujoco"] = ("kamel2015-triangle-mujoco", ["duration=1.0"])
    return seen


CASES = _cases()


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    root = tmp_path_factory.mktemp("ros2")
    out = {}
    for key, (name, sets) in CASES.items():
        if (key == "mujoco" and not _has("mujoco")) or (
            key.startswith("nmpc") and not _has("casadi")
        ):
            continue
        run, bag = root / key, root / f"{key}-bag"
        args = [x for s in sets for x in ("--set", s)]
        assert main(["run", name, "--out", str(run), "-q", "--no-figures", *args]) == 0
        assert main(["export", str(run), "--ros2", str(bag), "-q"]) == 0
        out[key] = (run, bag)
    return out


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def read_bag(bag: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, object]]], object]:
    """Types per topic, (log time, message) per topic, and the reader's metadata."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    msgs: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag], default_typestore=store) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for c, t, raw in reader.messages():
            msgs.setdefault(c.topic, []).append((t, reader.deserialize(raw, c.msgtype)))
        info = (reader.message_count, reader.start_time, reader.end_time)
    return types, msgs, info


def _yaw(q: object) -> float:
    return 2 * math.atan2(q.z, q.w)  # type: ignore[attr-defined]


@pytest.mark.parametrize("key", list(CASES))
def test_bag_is_read_back_with_the_run_values(key: str, bags: dict[str, tuple[Path, Path]]) -> None:
    if key not in bags:
        pytest.skip("mujoco or casadi not installed")
    run, bag = bags[key]
    assert (bag / "metadata.yaml").is_file() and (bag / f"{bag.name}_0.mcap").is_file()
    r = Result.load(run)
    types, msgs, (count, start, end) = read_bag(bag)
    T, K, V = len(r.times), len(r.update_times), len(r.vehicles)
    pos = list(r.position_indices)
    has_yaw = "theta" in r.state_names
    # types and counts
    assert types["/tf"] == TYPES["/tf"] and len(msgs["/tf"]) == T
    for v in r.vehicles:
        assert types[f"/vehicles/{v}/pose"] == TYPES["pose"]
        assert len(msgs[f"/vehicles/{v}/pose"]) == T
    plans = [t for t in types if t.endswith("/plan")]
    if run_model(r) is not None and r.plans.ndim == 4 and r.plans.shape[2] > 0:
        assert len(plans) == V
    for t in plans:
        assert types[t] == TYPES["plan"] and len(msgs[t]) == K
    pairs = [p for p in r.meta.get("pairs", []) if all(str(x) in r.vehicles for x in p)]
    assert ("/formation/links" in types) == bool(pairs)
    assert count == sum(len(m) for m in msgs.values())
    assert start == 0 and end == round(r.times[-1] * 1e9) + 1
    # values: every pose of one vehicle, and the transforms, at their stamps
    v = V - 1
    vid = r.vehicles[v]
    for k, (t_ns, m) in enumerate(msgs[f"/vehicles/{vid}/pose"]):
        assert t_ns == round(r.times[k] * 1e9)
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t_ns
        assert m.header.frame_id == "world"
        p = m.pose.position
        assert p.x == r.states[k, v, pos[0]]
        assert p.y == (r.states[k, v, pos[1]] if len(pos) > 1 else 0.0)
        if has_yaw:
            th = r.states[k, v, r.state_names.index("theta")]
            assert math.remainder(_yaw(m.pose.orientation) - th, 2 * math.pi) == pytest.approx(
                0, abs=1e-9
            )
        else:
            assert (m.pose.orientation.z, m.pose.orientation.w) == (0.0, 1.0)
    k = T // 2
    tf = msgs["/tf"][k][1]
    assert [x.child_frame_id for x in tf.transforms] == [f"vehicle/{u}" for u in r.vehicles]
    assert all(x.header.frame_id == "world" for x in tf.transforms)
    assert tf.transforms[v].transform.translation.x == r.states[k, v, pos[0]]
    # the predicted horizon starts at the vehicle's state at the update and has N + 1 poses
    for t in plans[:1]:
        u = r.vehicles.index(t.split("/")[2])
        j = K // 2
        t_ns, path = msgs[t][j]
        assert t_ns == round(r.update_times[j] * 1e9)
        assert len(path.poses) == r.plans.shape[2] + 1
        row = int(np.searchsorted(r.times, r.update_times[j] - 1e-9))
        assert path.poses[0].pose.position.x == pytest.approx(r.states[row, u, pos[0]], abs=1e-12)
    if pairs:
        line = msgs["/formation/links"][k][1].markers[0]
        assert line.type == 5 and len(line.points) == 2 * len(pairs)
        f, j = (r.vehicles.index(str(x)) for x in pairs[0])
        assert line.points[0].x == r.states[k, f, pos[0]]
        assert line.points[1].x == r.states[k, j, pos[0]]


def test_obstacle_markers_match_the_scenario(bags: dict[str, tuple[Path, Path]]) -> None:
    for key, (run, bag) in bags.items():
        sc = scenario.load(str(run / "scenario.toml"))
        r = Result.load(run)
        types, msgs, _ = read_bag(bag)
        obstacles = list(sc.obstacles) or (r.meta.get("obstacles") or [])
        cons = r.meta.get("consensus")
        if not obstacles and isinstance(cons, dict):
            obstacles = cons.get("obstacles") or []
        if not obstacles:
            assert "/obstacles" not in types, key
            continue
        assert types["/obstacles"] == TYPES["/obstacles"]
        # one at t = 0 and one per simulated second after
        assert len(msgs["/obstacles"]) == 1 + int(math.floor(r.times[-1] + 1e-9)), key
        markers = msgs["/obstacles"][0][1].markers
        assert len(markers) == len(obstacles)
        for m, ob in zip(markers, obstacles):
            ob = ob if isinstance(ob, dict) else ob.model_dump()
            assert m.lifetime.sec == 0 and m.lifetime.nanosec == 0 and m.frame_locked
            assert (m.pose.position.x, m.pose.position.y) == tuple(
                float(c) for c in ob["center"][:2]
            )
            if ob.get("shape", "circle") == "circle":
                assert m.type == 3 and m.scale.x == pytest.approx(2 * ob["radius"])
            else:
                assert m.type == 1 and (m.scale.x, m.scale.y) == tuple(
                    float(s) for s in ob["size"][:2]
                )


def test_message_definitions_are_the_standard_ones(bags: dict[str, tuple[Path, Path]]) -> None:
    """The ``ros2msg`` schemas in the bag are ROS 2 Humble's, as rosbags' type store spells them."""
    from mcap.reader import make_reader

    store = get_typestore(Stores.ROS2_HUMBLE)
    _run, bag = next(iter(bags.values()))
    with open(bag / f"{bag.name}_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert summary is not None
    for s in summary.schemas.values():
        assert s.encoding == "ros2msg"
        assert s.data.decode() == store.generate_msgdef(s.name, ros_version=2)[0], s.name
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_rate_and_errors(bags: dict[str, tuple[Path, Path]], tmp_path: Path, capsys) -> None:
    run, _ = bags["drhc-relative-"] if "drhc-relative-" in bags else next(iter(bags.values()))
    r = Result.load(run)
    bag = tmp_path / "b"
    assert main(["export", str(run), "--ros2", str(bag), "--rate", "2", "-q"]) == 0
    _types, msgs, _ = read_bag(bag)
    assert len(msgs["/tf"]) == int(math.floor(r.times[-1] * 2 + 1e-9)) + 1
    # the folder exists now: refused, one line, exit 2; and neither --mcap nor --ros2
    capsys.readouterr()
    assert main(["export", str(run), "--ros2", str(bag)]) == 2
    assert main(["export", str(run)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 2 and all(ln.startswith("flotilla: error: ") for ln in err)
    # both at once
    assert (
        main(
            [
                "export",
                str(run),
                "--ros2",
                str(tmp_path / "c"),
                "--mcap",
                str(tmp_path / "c.mcap"),
                "-q",
            ]
        )
        == 0
    )
    assert (tmp_path / "c" / "metadata.yaml").is_file() and (tmp_path / "c.mcap").is_file()
