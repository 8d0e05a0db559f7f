"""``flotilla analyze string SCENARIO``: the predicted string behaviour of a DRHC scenario.

For the scenario's own settings and every scheme of
:data:`flotilla.control.drhc.string_stability.SCHEMES` (same weights, horizon and
update period), the link-to-link map of the unconstrained local law, its
frequency response, ``rho_peak`` (the per-link amplification far down a chain)
and ``hinf``. The bidirectional topology is not a cascade of links: for it (the
scenario's own scheme when ``controller.topology = "bidirectional"``, and the
schemes of :data:`~flotilla.control.drhc.string_stability.CHAIN_SCHEMES`) the analysis
is of finite chains (:func:`~flotilla.control.drhc.string_stability.chain_analysis`):
the stacked closed loop's stability and every follower's H∞ gain from the leader's
reference velocity to its place error, for several chain lengths. Writes
``string.json`` and ``string.png`` (magnitudes against ω).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flotilla.control.drhc.string_stability import (
    CHAIN_SCHEMES,
    SCHEMES,
    analyze,
    chain_analysis,
    scheme_settings,
    unconstrained,
)
from flotilla.errors import ScenarioError
from flotilla.families.common import integrator_model
from flotilla.families.drhc import drhc_settings
from flotilla.scenario import Scenario

#: chain lengths of the bidirectional analysis (the scenario's own scheme, the comparison schemes)
CHAIN_SIZES = (10, 20, 50, 100)
COMPARE_SIZES = (10, 20, 50)


def string_analysis(
    sc: Scenario, n_freq: int = 400, chain_sizes: tuple[int, ...] = CHAIN_SIZES,
    compare_sizes: tuple[int, ...] = COMPARE_SIZES,
) -> dict[str, Any]:
    """The analysis of a scenario's scheme and of every comparison scheme.

    ``chain_sizes`` / ``compare_sizes``: the chain lengths of the bidirectional analysis
    of the scenario's own scheme and of the comparison schemes.
    """

    if sc.controller.type != "drhc":
        raise ScenarioError("controller.type", "the string analysis is of DRHC ('drhc')")
    if sc.model.type not in ("single_integrator", "double_integrator"):
        raise ScenarioError("model.type", "the string analysis needs an integrator model")
    if sc.controller.model != "relative":
        raise ScenarioError("controller.model", "the string analysis covers the relative model")
    if sc.controller.preview:
        raise ScenarioError("controller.preview", "the string analysis needs preview = false")
    base = integrator_model(sc)
    own = unconstrained(drhc_settings(sc))
    bidir = own.topology == "bidirectional"
    n_chain = max(10, n_freq // 2)
    try:
        out: dict[str, Any] = {
            "scenario": sc.name,
            "assumptions": "unconstrained local law (no u_max, no compatibility bound), homogeneous chain",
            "scheme": {
                "topology": own.topology, "input_reference": own.input_reference,
                "move_weight": own.move_weight, "spacing": own.spacing, "headway": own.headway,
            },
            "this": None if bidir else analyze(base, own, n_freq),
            "this_chain": chain_analysis(base, own, chain_sizes, n_chain) if bidir else None,
            "schemes": {},
            "chain_schemes": {},
        }
        for name in SCHEMES:
            if name.endswith("headway") and sc.model.type == "single_integrator":
                continue
            out["schemes"][name] = analyze(base, scheme_settings(own, name), n_freq)
        for name in CHAIN_SCHEMES:
            out["chain_schemes"][name] = chain_analysis(base, scheme_settings(own, name), compare_sizes, n_chain)
    except ValueError as exc:
        raise ScenarioError("controller", str(exc)) from None
    return out


def write_string_analysis(sc: Scenario, out: Path, n_freq: int = 400, **sizes: Any) -> tuple[Path, Path]:
    """Write ``string.json`` and ``string.png`` under ``out``.

    ``n_freq`` frequencies per curve; ``sizes``: ``chain_sizes`` / ``compare_sizes`` of
    :func:`string_analysis`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = string_analysis(sc, n_freq, **sizes)
    out.mkdir(parents=True, exist_ok=True)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.8))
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
    ax.set_title("link-to-link map (> 1: errors grow along the chain)", fontsize=9)
    ax.legend(fontsize=7)
    chains = [("this scenario", res["this_chain"])] if res["this_chain"] is not None else []
    chains += list(res["chain_schemes"].items())
    for k, (label, c) in enumerate(chains):
        longest = c["chains"][str(max(c["sizes"]))]
        resp = c["response"]
        for j, (name, mag) in enumerate((n, v) for n, v in resp.items() if n != "omega"):
            ax_label = f"{label}, {name} of {max(c['sizes'])}" + (" (unstable)" if not longest["stable"] else "")
            bx.loglog(resp["omega"], mag, color=f"C{k}", ls=("-", "--", ":")[j % 3], label=ax_label)
    top = bx.get_ylim()[1]
    bx.set_ylim(max(bx.get_ylim()[0], 1e-4 * top), top)  # the response vanishes at the Nyquist frequency
    bx.set_xlabel("ω (rad/s)")
    bx.set_ylabel("|T_b(e^{jωδ})| (s): place error per m/s of reference speed")
    bx.set_title("bidirectional chains: leader's reference speed to each follower's place error", fontsize=9)
    bx.legend(fontsize=6)
    fig.suptitle(f"{sc.name}: unconstrained DRHC law")
    fig.tight_layout()
    png = out / "string.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    js = out / "string.json"
    js.write_text(json.dumps(res, indent=1))
    return js, png


def summary_lines(res: dict[str, Any]) -> list[str]:
    """What ``flotilla analyze string`` prints: one line per scheme."""
    names = [*res["schemes"], *res["chain_schemes"], "this scenario"]
    width = max(len(k) for k in names)
    lines = []

    def chain_line(label: str, c: dict[str, Any]) -> str:
        parts = []
        for n in c["sizes"]:
            ch = c["chains"][str(n)]
            tag = "" if ch["stable"] else " UNSTABLE"
            parts.append(f"n={n}: tail/first {ch['tail_over_first']:.3g}, radius {ch['radius']:.4f}{tag}")
        return f"{label:<{width}}  H∞ of the place error, " + "; ".join(parts)

    if res["this"] is not None:
        lines.append(f"{'this scenario':<{width}}  rho_peak {res['this']['rho_peak']:.4f}  hinf {res['this']['hinf']:.4f}")
    else:
        lines.append(chain_line("this scenario", res["this_chain"]))
    for name, a in res["schemes"].items():
        lines.append(f"{name:<{width}}  rho_peak {a['rho_peak']:.4f}  hinf {a['hinf']:.4f}")
    for name, c in res["chain_schemes"].items():
        lines.append(chain_line(name, c))
    return lines + LEGEND


#: what each printed quantity is (printed under the table)
LEGEND = [
    "",
    "rho_peak   predicted per-link factor: peak over frequency of the spectral radius of the link map G "
    "(link error -> next link's error); how much errors grow (> 1) or shrink (< 1) per link far down a long chain",
    "hinf       H-infinity norm of G (peak of its largest singular value): < 1 suffices for l2 string stability; "
    "it can exceed 1 while rho_peak < 1 (a transient gain over a few links, not growth along the chain)",
    "tail/first bidirectional chains (not a cascade, no link map): predicted H-infinity norm of the last "
    "follower's place error over the first's, for n followers; radius: spectral radius of the whole chain's "
    "closed loop (> 1: UNSTABLE)",
    "A run's string_gain (flotilla run) is fitted from its simulated peak link errors along the tree, so it "
    "compares with rho_peak, measured over the few links of that run",
]
