"""Uncertainty that covers the truth: the AR(1)-plus-white likelihood against its dense
form, the realistic field-case synthesiser's ingredients (none biases the fit), and the
coverage of the intervals over many synthetic field cases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import cholesky, solve_triangular

from dirtcone.model._regression import kalman_gains as _kalman_gains
from dirtcone.model._regression import kalman_whiten as _kalman_whiten
from dirtcone.pipeline.melt_job import fit_field_case
from dirtcone.weather.synthetic import Ingredients, field_case

IDEAL = Ingredients(station_above_m=0.0, logger_gap_minutes=0.0, sensor_noise=False,
                    frame_offset_s=0.0, white_noise_m=0.0, ar1_sigma_m=0.0)


def test_kalman_whitening_equals_the_dense_cholesky_form():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 50, 40))
    t[5:] += 8.0                                   # a night without frames
    rho, w = 0.7, 0.25
    phi = rho ** np.diff(t)
    corr = (1 - w) * rho ** np.abs(t[:, None] - t[None, :])
    np.fill_diagonal(corr, 1.0)
    low = cholesky(corr, lower=True)
    x = rng.normal(size=(t.size, 3))
    gain, sd = _kalman_gains(phi, 1 - w, w)
    np.testing.assert_allclose(_kalman_whiten(x, phi, gain, sd),
                               solve_triangular(low, x, lower=True), atol=1e-10)
    # the log-determinant the likelihood uses
    assert np.log(sd).sum() == pytest.approx(np.log(np.diag(low)).sum(), rel=1e-10)


@pytest.mark.parametrize("label, ingredients", [
    ("ideal", IDEAL),
    ("station 600 m above", dataclasses.replace(IDEAL, station_above_m=600.0)),
    ("90-min logger gap", dataclasses.replace(IDEAL, logger_gap_minutes=90.0)),
    ("sensor noise, night offsets", dataclasses.replace(IDEAL, sensor_noise=True)),
    ("frames 5 min off the logger grid", dataclasses.replace(IDEAL, frame_offset_s=300.0)),
])
def test_no_ingredient_of_a_realistic_station_biases_the_fit(tmp_path, label, ingredients):
    # noise-free observations: what is left is the bias of the chain (reader, QC, site
    # correction, gap bridging, interval timing)
    case = field_case(1, ingredients=ingredients)
    fit = fit_field_case(case, tmp_path, model="constant-T", uncertainty="covariance")
    alpha, h = fit.values
    assert alpha == pytest.approx(0.32, abs=0.004), label      # sampling sd ~0.025
    assert h == pytest.approx(14.8, abs=0.25), label            # sampling sd ~0.9


def test_the_field_case_truth_is_the_lowering_at_the_frame_times():
    case = field_case(2, ingredients=dataclasses.replace(IDEAL, frame_offset_s=180.0))
    f = case.frames
    assert np.all(np.diff(f["z_true_m"]) > -1e-12) and f["z_true_m"].iloc[0] == 0.0
    assert set(f["time"].dt.minute) == {3}
    assert f["time"].dt.hour.min() == 4 and f["time"].dt.hour.max() == 20
    np.testing.assert_allclose(f["z_ice_m"], f["z_true_m"])     # no noise asked for
    noisy = field_case(2)
    resid = noisy.frames["z_ice_m"] - noisy.frames["z_true_m"]
    assert 0.003 < resid.std() < 0.0065                          # AR(1) 4 mm + white 2 mm
    assert np.corrcoef(resid[1:], resid[:-1])[0, 1] > 0.4


@pytest.mark.slow
def test_ar1_intervals_cover_the_truth_over_sixty_field_cases(tmp_path):
    truth = np.array([0.32, 14.8])
    z = []
    for seed in range(60):
        fit = fit_field_case(field_case(seed), tmp_path, model="constant-T",
                             uncertainty="ar1")
        z.append(np.abs(fit.values - truth) / fit.stderr)
    z = np.array(z)
    # the 100-seed benchmark gives 65/64 % and 93/93 %; 60 seeds scatter by ~6 %
    assert np.all((z < 1).mean(axis=0) >= 0.55), (z < 1).mean(axis=0)
    assert np.all((z < 2).mean(axis=0) >= 0.85), (z < 2).mean(axis=0)
