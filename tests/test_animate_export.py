"""flotilla animate and flotilla export --mcap on run folders of every kind.

The runs are short (2 s) and the animations small (a few frames of 320 x 240 pixels).
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from flotilla.cli import main
from flotilla.sim.result import Result

imageio = pytest.importorskip("imageio")
pytest.importorskip("mcap_protobuf")
pytest.importorskip("foxglove_schemas_protobuf")
pytest.importorskip("foxglove")

from flotilla.export import export_mcap  # noqa: E402
from flotilla.viz import animate as anim  # noqa: E402

RUNS = {
    "drhc": ("wang2011-sim1-relative", []),  # 1-D double integrators, horizon 10 steps
    "consensus": ("elkamel2009-obstacle", []),  # single integrators, a circle, a target
    "wheeled": ("kamel2015-obstacles", ["duration=2.0"]),  # unicycles, boxes
    "physics": ("kamel2015-triangle-mujoco", []),  # MuJoCo robots
}
SMALL = ["--size", "320x240", "--dpi", "60", "-q"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for key, (name, extra) in RUNS.items():
        if key == "physics":
            pytest.importorskip("mujoco")
        d = root / key
        sets = [x for a in ["duration=2.0", *extra] for x in ("--set", a)]
        assert main(["run", name, "--out", str(d), "-q", "--no-figures", *sets]) == 0
        out[key] = d
    return out


# -- animations ---------------------------------------------------------------------------
@pytest.mark.parametrize("key", list(RUNS))
def test_animate_mp4_is_written_and_readable(key: str, runs: dict[str, Path], tmp_path: Path) -> None:
    f = tmp_path / f"{key}.mp4"
    assert main(["animate", str(runs[key]), "--out", str(f), "--max-frames", "6", *SMALL]) == 0
    assert f.stat().st_size > 0
    reader = imageio.v2.get_reader(str(f))
    try:
        assert reader.count_frames() == 6
        frame = reader.get_data(0)
    finally:
        reader.close()
    assert frame.shape == (240, 320, 3)
    assert frame.std() > 0  # something is drawn


def test_animate_gif_and_png(runs: dict[str, Path], tmp_path: Path) -> None:
    from PIL import Image

    g = tmp_path / "a.gif"
    assert main(["animate", str(runs["wheeled"]), "--out", str(g), "--max-frames", "5", *SMALL]) == 0
    with Image.open(g) as im:
        assert im.n_frames == 5 and im.size == (320, 240)
    p = tmp_path / "a.png"
    assert main(["animate", str(runs["physics"]), "--out", str(p), "--at", "1.0", *SMALL]) == 0
    with Image.open(p) as im:
        assert im.size == (320, 240)


def test_animate_falls_back_to_gif_without_ffmpeg(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(anim, "ffmpeg_available", lambda: False)
    a = anim.animate(runs["drhc"], tmp_path / "x.mp4", max_frames=3, width=160, height=120, dpi=40)
    assert a.format == "gif" and a.path == tmp_path / "x.gif" and a.path.stat().st_size > 0
    assert "GIF" in a.note


def test_default_output_is_in_the_run_folder(runs: dict[str, Path]) -> None:
    a = anim.animate(runs["consensus"], max_frames=2, width=160, height=120, dpi=40)
    assert a.path == runs["consensus"] / "animation.mp4" and a.path.stat().st_size > 0
    a.path.unlink()


def test_scene_has_links_obstacles_and_horizons(runs: dict[str, Path]) -> None:
    for key, pairs, obstacles, oriented in (
        ("drhc", 2, 0, False),
        ("consensus", 0, 1, True),
        ("wheeled", 2, 10, True),
        ("physics", 2, 0, True),
    ):
        r = Result.load(runs[key])
        sc = anim.make_scene(r, anim.run_model(r), anim.run_obstacles(r, runs[key]), max_frames=4)
        assert len(sc.times) == 4 and sc.times[-1] == r.times[-1]
        assert len(sc.pairs) == pairs
        assert len(sc.obstacles) == obstacles
        assert (sc.headings is not None) == oriented
        assert sc.predictions is not None
        assert sc.predictions.shape[2] == r.plans.shape[2] + 1
    assert anim.make_scene(Result.load(runs["consensus"])).target is not None


@pytest.mark.parametrize("key", ["drhc", "wheeled"])
def test_predicted_horizon_is_the_integrated_plan(key: str, runs: dict[str, Path]) -> None:
    """The plan's first interval is what the plant applied: its end is the next update's state."""
    r = Result.load(runs[key])
    pred = anim.predicted_states(r, anim.run_model(r))
    assert pred is not None
    rows = np.searchsorted(r.times, r.update_times - 1e-9)
    np.testing.assert_allclose(pred[:, :, 0], r.states[rows], atol=1e-12)
    tol = 1e-9 if key == "drhc" else 1e-7  # exact ZOH; RK4 on the unicycle
    np.testing.assert_allclose(pred[:-1, :, 1], r.states[rows[1:]], atol=tol)


# -- MCAP -----------------------------------------------------------------------------------
def read_mcap(path: Path) -> tuple[Counter[str], dict[str, list], set[str]]:
    """Every message, decoded by the mcap reader's protobuf decoder (JSON: json)."""
    import json

    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    counts: Counter[str] = Counter()
    msgs: dict[str, list] = {}
    factory = DecoderFactory()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name for s in summary.schemas.values()}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                assert decoder is not None, channel.topic
                decoded = decoder(message.data)
            msgs.setdefault(channel.topic, []).append((message.log_time, decoded))
    return counts, msgs, schemas


def test_mcap_of_a_physics_run(runs: dict[str, Path], tmp_path: Path) -> None:
    f = tmp_path / "run.mcap"
    assert main(["export", str(runs["physics"]), "--mcap", str(f), "-q"]) == 0
    r = Result.load(runs["physics"])
    T, K = len(r.times), len(r.update_times)
    counts, msgs, schemas = read_mcap(f)
    assert schemas == {
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.PosesInFrame",
        "foxglove.SceneUpdate",
        "flotilla.VehicleStats",
    }
    expected = {"/tf": T, "/vehicles": T, "/formation/links": T}
    for v in r.vehicles:
        expected[f"/vehicles/{v}/pose"] = T
        expected[f"/vehicles/{v}/plan"] = K
        expected[f"/vehicles/{v}/stats"] = K
    assert dict(counts) == expected
    # a few values: pose, heading, time stamp, formation link, plan
    k = T // 2
    t_ns, pose = msgs["/vehicles/2/pose"][k]
    assert t_ns == round(r.times[k] * 1e9)
    assert pose.frame_id == "world"
    assert pose.pose.position.x == pytest.approx(r.states[k, 1, 0])
    assert pose.pose.position.y == pytest.approx(r.states[k, 1, 1])
    q = pose.pose.orientation
    assert math.remainder(2 * math.atan2(q.z, q.w) - r.states[k, 1, 2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    tf = msgs["/tf"][k][1]
    assert [t.child_frame_id for t in tf.transforms] == [f"vehicle/{v}" for v in r.vehicles]
    line = msgs["/formation/links"][k][1].entities[0].lines[0]
    assert len(line.points) == 2 * len(r.meta["pairs"])
    plan = msgs["/vehicles/1/plan"][3][1]
    assert len(plan.poses) == r.plans.shape[2] + 1
    row = int(np.searchsorted(r.times, r.update_times[3] - 1e-9))
    assert plan.poses[0].position.x == pytest.approx(r.states[row, 0, 0])
    box = msgs["/vehicles"][0][1].entities[0].cubes[0]
    fp = r.meta["plant"]["footprint"]
    assert box.size.x == pytest.approx(fp["front"] - fp["back"])


def test_mcap_of_other_runs(runs: dict[str, Path], tmp_path: Path) -> None:
    # potential-field run with ten boxes, exported at 10 Hz
    e = export_mcap(runs["wheeled"], tmp_path / "w.mcap", rate=10.0)
    counts, msgs, _ = read_mcap(e.path)
    assert counts["/obstacles"] == 1
    assert counts["/tf"] == 21  # 2 s at 10 Hz, both ends
    assert dict(counts) == e.counts
    obs = msgs["/obstacles"][0][1].entities
    assert len(obs) == 10 and obs[0].cubes[0].size.x == pytest.approx(1.0)
    # consensus: a circle, no leader-follower pairs
    e = export_mcap(runs["consensus"], tmp_path / "c.mcap")
    counts, msgs, _ = read_mcap(e.path)
    assert "/formation/links" not in counts
    cyl = msgs["/obstacles"][0][1].entities[0].cylinders[0]
    r = Result.load(runs["consensus"])
    assert cyl.size.x == pytest.approx(2 * r.meta["consensus"]["obstacles"][0]["radius"])
    # 1-D DRHC: positions on the x axis
    e = export_mcap(runs["drhc"], tmp_path / "d.mcap")
    counts, msgs, _ = read_mcap(e.path)
    r = Result.load(runs["drhc"])
    assert counts["/vehicles/3/pose"] == len(r.times)
    last = msgs["/vehicles/3/pose"][-1][1].pose.position
    assert (last.x, last.y) == (pytest.approx(r.states[-1, 2, 0]), 0.0)


def test_bad_run_folders_give_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    for args in (
        ["animate", str(tmp_path / "nope")],
        ["export", str(tmp_path / "nope"), "--mcap", str(tmp_path / "x.mcap")],
        ["animate", str(tmp_path), "--out", str(tmp_path / "x.avi")],
        ["animate", str(tmp_path), "--size", "big"],
    ):
        assert main(args) == 2
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("flotilla: error: "), err
    assert not (tmp_path / "x.mcap").exists()


def test_help(capsys) -> None:
    for cmd in (["animate"], ["export"]):
        with pytest.raises(SystemExit) as exc:
            main([*cmd, "--help"])
        assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--mcap" in out and "--max-frames" in out
