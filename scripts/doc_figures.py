"""Write the run figures shown in docs/figures.md (docs/img/*.png) from three short runs.

    python scripts/doc_figures.py            # writes docs/img/, ~1 min of one core

- random transitions of 30 vehicles in a disc (corridor keep-out, priority rule,
  ``model.v_max = 1``): positions with starts, goals reached, time marks, the closest
  approach; inputs against ±u_max; speeds against v_max;
- the generated 2-D fleet (``scale``, a tree of 60 on a grid): reference places, the place
  error against the depth in the tree;
- the same scale fleet at 1,000 vehicles: percentile bands.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from flotilla import build, scenario
from flotilla.viz import figures as F

RUNS = {
    "transitions": ("swap-circle", ["vehicles.count=30", "vehicles.transitions=random", "vehicles.shape=disc",
                                    "vehicles.route=straight", "model.v_max=1.0", "seed=1", "duration=30.0"]),
    "tree": ("scale", ["vehicles.count=60", "vehicles.topology=tree", "model.dimension=2", "vehicles.shape=grid",
                       'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0,0.5]}}]', "duration=12.0"]),
    "scale1000": ("scale", ["vehicles.count=1000", "duration=8.0"]),
}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "img")
    out = ap.parse_args().out
    res = {k: build.simulate(scenario.load(name, sets)) for k, (name, sets) in RUNS.items()}
    shots = {
        "positions-transitions": F.positions(res["transitions"]),
        "inputs-transitions": F.inputs(res["transitions"]),
        "speed-transitions": F.speed(res["transitions"]),
        "positions-tree": F.positions(res["tree"]),
        "chain-tree": F.chain(res["tree"]),
        "formation-error-1000": F.formation_error(res["scale1000"]),
        "chain-1000": F.chain(res["scale1000"]),
        "cost-1000": F.costs(res["scale1000"]),
    }
    for name, fig in shots.items():
        assert fig is not None, name
        print(F.save_figure(fig, out / f"{name}.png", F.RUN_DPI, fixed=True))


if __name__ == "__main__":
    main()
