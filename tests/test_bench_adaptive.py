"""``depthlight bench --adaptive``'s error decomposition: one render's RMSE, and the bias left when
the renders' own noise is taken out."""

import numpy as np
import pytest

from depthlight_usd.bench.adaptive import _errors


def test_the_bias_rmse_takes_the_renders_noise_out():
    rng = np.random.default_rng(3)
    truth = rng.uniform(0.2, 0.8, (40, 50, 3))
    pixels = np.zeros((40, 50), bool)
    pixels[5:35, 10:40] = True
    bias, sigma = 0.01, 0.03
    comps = [truth + bias + sigma * rng.standard_normal(truth.shape) for _ in range(4)]
    rmse, bias_rmse, noise = _errors(comps, truth, pixels)
    assert rmse == pytest.approx(np.hypot(bias, sigma), rel=0.03)   # one render: noise and bias together
    assert bias_rmse == pytest.approx(bias, rel=0.15)                  # 3x below the RMSE, recovered
    assert noise == pytest.approx(sigma, rel=0.03)
    # one render has no noise estimate; no pixel gives nan
    assert np.isnan(_errors(comps[:1], truth, pixels)[1])
    assert all(np.isnan(v) for v in _errors(comps, truth, np.zeros_like(pixels)))
