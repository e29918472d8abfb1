"""Uncertainties that hold jointly (issue #23): the Mahalanobis distance with the fit's
covariance, the test that chooses an MCMC posterior, the albedo check along the ridge."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from dirtcone.errors import DirtconeWarning
from dirtcone.model.melt_fit import (
    albedo_check,
    fit_melt,
    joint_deviation,
    replace,
    ridge_at_albedo,
)
from dirtcone.weather.synthetic import Truth, synthetic_ablation, synthetic_station, truth_forcing


def test_joint_deviation_of_the_issue_example():
    # alpha -0.7 sigma, h_eff -0.1 sigma, correlation +0.992: each agrees, the pair not
    r = 0.992
    cov = np.array([[1.0, r], [r, 1.0]])
    j = joint_deviation([-0.7, -0.1], cov, [0.0, 0.0], names=("a", "h"))
    d2 = (0.49 - 2 * r * 0.07 + 0.01) / (1 - r * r)
    assert j.d2 == pytest.approx(d2, rel=1e-12) and j.dof == 2
    assert j.p_value == pytest.approx(math.exp(-d2 / 2), rel=1e-9)   # chi2 with 2 dof
    assert j.verdict == "differs" and j.sigma_equivalent > 4
    # one parameter: d2 is z^2 and the verdict that of |z|
    one = joint_deviation([2.5], [[1.0]], [0.0])
    assert one.d2 == pytest.approx(6.25) and one.sigma_equivalent == pytest.approx(2.5)
    assert one.verdict == "marginal"
    assert joint_deviation([1.0, 1.0], np.eye(2), [0.0, 0.0]).verdict == "agrees"


@pytest.fixture(scope="module")
def station():
    st = synthetic_station(seed=5, days=10.0)
    return truth_forcing(st, station_altitude_m=2600.0, site_altitude_m=2000.0)


def _series(forcing, origin, truth, seed=0, noise_m=0.004):
    obs = synthetic_ablation(forcing, origin, truth, seed=seed, noise_m=noise_m)
    t = (obs["time"] - origin).dt.total_seconds().to_numpy()
    return t, -obs["z_ice_m"].to_numpy()


def test_a_quadratic_white_noise_fit_keeps_its_covariance(station):
    forcing, origin = station
    t, z = _series(forcing, origin, Truth(model="constant-T"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DirtconeWarning)
        fit = fit_melt("constant-T", forcing, t, z, uncertainty="covariance",
                       posterior="auto")
    assert fit.posterior is None and fit.posterior_test.startswith("quadratic")
    np.testing.assert_allclose(fit.covariance, np.outer(fit.stderr, fit.stderr)
                               * fit.correlation)
    j = fit.joint_deviation({"alpha_ice": 0.32, "h_eff_W_m2K": 14.8})
    assert j.dof == 2 and j.d2 < 13.8            # p > 0.001


def test_a_parameter_near_its_bound_gets_the_posterior(station):
    forcing, origin = station
    t, z = _series(forcing, origin, Truth(model="time-T", h_eff_W_m2K=0.3), noise_m=0.006)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DirtconeWarning)
        fit = fit_melt("time-T", forcing, t, z, uncertainty="covariance", seed=1,
                       posterior="auto")
    assert fit.posterior is not None, fit.posterior_test
    assert fit.posterior_test.startswith("bound test")
    post = fit.posterior
    k = fit.param_names.index("h_eff_W_m2K")
    assert np.all(post.samples[:, k] >= 0.0)      # the prior keeps h_eff physical
    assert post.p16[k] >= 0.0 and post.p84[k] > post.p16[k]
    assert fit.stderr[k] == pytest.approx(post.stderr[k])
    assert 0.15 < post.acceptance < 0.8
    assert "MCMC posterior" in fit.stderr_method


def test_albedo_check_gives_the_ridge_at_the_measured_albedo(station):
    forcing, origin = station
    t, z = _series(forcing, origin, Truth(model="constant-T"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DirtconeWarning)
        fit = fit_melt("constant-T", forcing, t, z, uncertainty="covariance")
    name, h_c, h_c_se, lower = ridge_at_albedo(fit, 0.6)
    c = fit.covariance
    assert name == "h_eff_W_m2K" and lower == 0.0
    assert h_c == pytest.approx(fit.values[1] + c[1, 0] / c[0, 0] * (0.6 - fit.values[0]))
    assert h_c_se < fit.stderr[1]                 # conditional on alpha: narrower
    msg = albedo_check(fit, 0.6, 0.005)
    assert msg is not None and "along the fit's ridge" in msg
    # the issue's KPC_L fit: alpha_ice 0.769 +- 0.075, h_eff 15.4 +- 4.3, correlation
    # +0.999, against the station's 0.416 +- 0.005: the ridge puts h_eff below 0 there
    kpc = replace(fit, values=np.array([0.769, 15.4]), stderr=np.array([0.075, 4.3]),
                  correlation=np.array([[1.0, 0.999], [0.999, 1.0]]))
    _, h_kpc, _, _ = ridge_at_albedo(kpc, 0.416)
    assert h_kpc == pytest.approx(15.4 + 0.999 * 4.3 / 0.075 * (0.416 - 0.769))
    far = albedo_check(kpc, 0.416, 0.005)
    assert h_kpc < 0 and "+4.7 sigma" in far and "no term that reconciles" in far


def test_the_poorly_separated_note_says_to_judge_jointly(station):
    forcing, origin = station
    t, z = _series(forcing, origin, Truth(model="constant-T"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DirtconeWarning)
        fit = fit_melt("constant-T", forcing, t, z, uncertainty="covariance")
    notes = [w for w in fit.warnings if "poorly separated" in w]
    assert notes and "jointly" in notes[0] and "correspondingly large" not in notes[0]
