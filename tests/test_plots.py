"""Fig. 5 / Fig. 6 analogues are written as readable PNGs."""

from __future__ import annotations

import numpy as np
import pytest

from rcrid_nodes import factorizations as fz
from rcrid_nodes.controller import cexp
from rcrid_nodes.gain_bounds import elementwise_bounds, singular_value_bounds
from rcrid_nodes.lti import freqresp
from rcrid_nodes.model_set import dual_youla_lft
from rcrid_nodes.plots import plot_elementwise, plot_singular_values
from rcrid_nodes.weights import default_weights
from sim_plant.model import true_plant, true_plant_frf


@pytest.fixture(scope="module")
def model_set():
    C, W = cexp(), default_weights()
    lcf = fz.coinner_lcf(C, W)
    rcf = fz.weighted_normalized_rcf(C, W)
    P_hat = true_plant("nominal")
    N_hat, D_hat = fz.control_relevant_rcf(P_hat, lcf, W, C)
    f = np.geomspace(0.5, 1249, 800)
    lft = dual_youla_lft(*(freqresp(s, f) for s in (N_hat, D_hat, rcf.Nc, rcf.Dc)), f_hz=f)
    return f, lft


def _png_ok(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000


def test_fig5_and_fig6(model_set, tmp_path):
    f, lft = model_set
    gamma = 1.0  # large enough that beta is infinite somewhere (shaded to the top)
    eb = elementwise_bounds(lft, gamma)
    sb = singular_value_bounds(lft, gamma)
    assert np.any(np.isinf(eb.beta)) and np.any(np.isfinite(eb.beta))
    lines = f[::7]
    p5 = plot_elementwise(tmp_path / "fig5.png", f, eb.alpha, eb.beta, lft.h22,
                          frf_f_hz=lines, frf=true_plant_frf(lines, "x_far"))
    p6 = plot_singular_values(tmp_path / "fig6.png", f, sb.alpha, sb.beta, lft.h22)
    _png_ok(p5)
    _png_ok(p6)
