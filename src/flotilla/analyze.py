"""``flotilla analyze string SCENARIO``: the predicted string behaviour of a DRHC scenario.

For the scenario's own settings and every scheme of
:data:`flotilla.control.string_stability.SCHEMES` (same weights, horizon and
update period), the link-to-link map of the unconstrained local law, its
frequency response, ``rho_peak`` (the per-link amplification far down a chain)
and ``hinf``. Writes ``string.json`` and ``string.png`` (magnitude against ω).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flotilla.control.string_stability import SCHEMES, analyze, scheme_settings, unconstrained
from flotilla.errors import ScenarioError
from flotilla.families.drhc import drhc_settings, make_model
from flotilla.scenario import Scenario


def string_analysis(sc: Scenario, n_freq: int = 400) -> dict[str, Any]:
    """The analysis of a scenario's scheme and of every comparison scheme."""

    if sc.controller.type != "drhc":
        raise ScenarioError("controller.type", "the string analysis is of DRHC ('drhc')")
    if sc.model.type not in ("single_integrator", "double_integrator"):
        raise ScenarioError("model.type", "the string analysis needs an integrator model")
    if sc.controller.model != "relative":
        raise ScenarioError("controller.model", "the string analysis covers the relative model")
    if sc.controller.preview:
        raise ScenarioError("controller.preview", "the string analysis needs preview = false")
    base = make_model(sc)
    own = unconstrained(drhc_settings(sc))
    try:
        out: dict[str, Any] = {
            "scenario": sc.name,
            "assumptions": "unconstrained local law (no u_max, no compatibility bound), homogeneous chain",
            "scheme": {
                "topology": own.topology, "input_reference": own.input_reference,
                "move_weight": own.move_weight, "spacing": own.spacing, "headway": own.headway,
            },
            "this": None if own.topology == "bidirectional" else analyze(base, own, n_freq),
            "schemes": {},
        }
        for name in SCHEMES:
            if name.endswith("headway") and sc.model.type == "single_integrator":
                continue
            out["schemes"][name] = analyze(base, scheme_settings(own, name), n_freq)
    except ValueError as exc:
        raise ScenarioError("controller", str(exc)) from None
    return out


def write_string_analysis(sc: Scenario, out: Path) -> tuple[Path, Path]:
    """Write ``string.json`` and ``string.png`` under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = string_analysis(sc)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    rows: list[tuple[str, Any, str | None, float]] = []
    if res["this"] is not None:
        rows.append(("this scenario", res["this"], "k", 2.5))
    rows += [(name, a, None, 1.2) for name, a in res["schemes"].items()]
    for label, a, color, lw in rows:
        w = a["response"]["omega"][1:]
        ax.loglog(w, a["response"]["rho"][1:], label=f"{label} (peak {a['rho_peak']:.3g})", color=color, lw=lw)
    ax.axhline(1.0, color="0.5", ls="--", lw=1)
    ax.set_xlabel("ω (rad/s)")
    ax.set_ylabel("per-link gain ρ(G(e^{jωδ}))")
    ax.set_title(f"{sc.name}: link-to-link map of the DRHC law (> 1: errors grow along the chain)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    png = out / "string.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    js = out / "string.json"
    js.write_text(json.dumps(res, indent=1))
    return js, png
