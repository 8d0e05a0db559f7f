"""``flotilla analyze string``: the bidirectional chains' numbers, checked against time-domain runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flotilla import scenario
from flotilla.analyze import LEGEND, summary_lines, write_string_analysis
from flotilla.control.drhc.string_stability import (
    CHAIN_SCHEMES,
    chain_model,
    chain_response,
    scheme_settings,
    unconstrained,
)
from flotilla.families.common import integrator_model
from flotilla.families.drhc import drhc_settings


def test_analyze_string_writes_the_bidirectional_chains(tmp_path: Path) -> None:
    sc = scenario.load("scale", ['controller.topology="bidirectional"', 'controller.input_reference="predecessor"',
                                 "controller.horizon=1.0"])  # a short horizon keeps the test quick
    js, png = write_string_analysis(sc, tmp_path, n_freq=40, chain_sizes=(4, 12), compare_sizes=(6,))
    assert png.stat().st_size > 0
    res = json.loads(js.read_text())
    assert res["this"] is None  # no link map: not a cascade
    chains = res["this_chain"]["chains"]
    assert sorted(map(int, chains)) == [4, 12]
    for n, c in chains.items():
        assert len(c["hinf"]) == int(n)
        assert c["stable"] == (c["radius"] < 1.0)
        assert c["tail_over_first"] == pytest.approx(c["hinf"][-1] / c["hinf"][0])
    assert set(res["chain_schemes"]) == set(CHAIN_SCHEMES)
    lines = summary_lines(res)
    assert len(lines) == 1 + len(res["schemes"]) + len(CHAIN_SCHEMES) + len(LEGEND)
    # every quantity printed is said in the legend under the table
    assert all(any(line.startswith(q) for line in LEGEND) for q in ("rho_peak", "hinf", "tail/first"))
    unstable = [not c["stable"] for c in res["this_chain"]["chains"].values()]
    assert lines[0].count("UNSTABLE") == sum(unstable)


def test_chain_frequency_response_is_the_sinusoidal_steady_state() -> None:
    """|T_b(e^{jωδ})| = steady amplitude of the place error under a sinusoidal leader speed.

    A direct time-domain run of the stacked loop (reference position integrated
    step by step) against the frequency response, on a stable bidirectional chain.
    """
    sc = scenario.load("scale", ["controller.compatibility=false"])
    settings = scheme_settings(unconstrained(drhc_settings(sc)), "bidirectional+input_reference+move")
    n, dt = 6, settings.update_period
    cm = chain_model(integrator_model(sc), settings, n)
    assert np.abs(np.linalg.eigvals(cm.A.toarray())).max() < 1.0
    omega = 0.7  # rad/s
    place, _ = chain_response(cm, np.array([np.exp(1j * omega * dt)]))
    predicted = np.abs(place[0, :, 0, 0])
    K = 6000
    X = np.zeros(cm.A.shape[0])
    p_r = 0.0
    own = [b * cm.block for b in range(1, n + 1)]
    eps = np.empty((K, n))
    for k in range(K):
        eps[k] = X[own] - X[0]
        v_r = np.cos(omega * k * dt)
        X = cm.A @ X + cm.B @ np.array([p_r, v_r])
        p_r += dt * v_r
    tail = eps[K // 2 :]
    kk = np.arange(K // 2, K)
    # least-squares amplitude of the cos/sin at ω over the second half (transients gone)
    basis = np.stack([np.cos(omega * kk * dt), np.sin(omega * kk * dt), np.ones_like(kk, float)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, tail, rcond=None)
    measured = np.hypot(coef[0], coef[1])
    np.testing.assert_allclose(measured, predicted, rtol=1e-3)
