"""Per-point uncertainties (tracks.csv's H_sigma_m, z_ice_sigma_m) as weights of the fits.

On synthetic series with heteroscedastic errors the weighted fits' estimates are closer
to the truth than the unweighted ones and their intervals cover it; equal sigmas give the
unweighted result exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from dirtcone.model.cone import ConeParameters, cone_curve
from dirtcone.model.fitting import fit_parameter
from dirtcone.model.melt_fit import fit_melt
from dirtcone.weather.synthetic import Truth, synthetic_ablation, synthetic_station, truth_forcing

FIELD = ConeParameters(geometry="3d", R0_m=0.26, e_t0_m=0.10, theta0_deg=55.0, theta_deg=49.0,
                       A=0.6, delta_m=0.05, V0_m3=0.019, f=1.4)


def _cone_series(seed, n=40):
    """H(z_ice) of the field cone with errors in both variables: 30 % of the points ten
    times noisier than the rest (a frame in the rain, a shifted camera)."""
    rng = np.random.default_rng(seed)
    z = np.linspace(0.02, 1.2, n)
    H = cone_curve(FIELD, z).H_m
    sH = np.where(rng.random(n) < 0.3, 0.08, 0.008)
    sz = np.where(rng.random(n) < 0.3, 0.05, 0.005)
    zo, Ho = z + rng.normal(0, sz), H + rng.normal(0, sH)
    ok = zo >= 0
    return zo[ok], Ho[ok], sH[ok], sz[ok]


def test_cone_fit_weighted_by_both_sigmas_is_closer_to_the_truth_and_covers_it():
    start = FIELD.replace(f=1.0)
    err_u, err_w, hits = [], [], 0
    seeds = range(8)
    for seed in seeds:
        z, H, sH, sz = _cone_series(seed)
        fu = fit_parameter(start, "f", z, H)
        fw = fit_parameter(start, "f", z, H, H_sigma_m=sH, z_ice_sigma_m=sz)
        err_u.append(fu.value - FIELD.f)
        err_w.append(fw.value - FIELD.f)
        hits += abs(fw.value - FIELD.f) < 2 * fw.stderr
    rms_u, rms_w = np.sqrt(np.mean(np.square(err_u))), np.sqrt(np.mean(np.square(err_w)))
    # measured: 0.014 weighted against 0.054 unweighted (12 seeds)
    assert rms_w < 0.6 * rms_u, (rms_w, rms_u)
    # 2-sigma intervals: 95 % expected; 6 of 8 fails only with a broken standard error
    assert hits >= 6, hits


def test_cone_fit_with_equal_sigmas_is_the_unweighted_fit():
    z, H, _, _ = _cone_series(3)
    start = FIELD.replace(f=1.0)
    fu = fit_parameter(start, "f", z, H)
    fw = fit_parameter(start, "f", z, H, H_sigma_m=np.full(z.size, 0.02))
    assert fw.value == fu.value
    assert fw.stderr == fu.stderr
    assert fw.rmse_m == fu.rmse_m


def test_cone_fit_refuses_sigmas_of_the_wrong_length():
    from dirtcone.errors import ModelDomainError

    z, H, sH, _ = _cone_series(1)
    with pytest.raises(ModelDomainError, match="H_sigma_m must have one value per"):
        fit_parameter(FIELD, "f", z, H, H_sigma_m=sH[:-1])


@pytest.fixture(scope="module")
def synth():
    st = synthetic_station(seed=11, days=12.0)
    forcing, origin = truth_forcing(st, station_altitude_m=2600.0, site_altitude_m=2000.0)
    return forcing, origin


def _melt_series(forcing, origin, truth, seed):
    obs = synthetic_ablation(forcing, origin, truth, seed=seed, noise_m=0.0)
    t = (obs["time"] - origin).dt.total_seconds().to_numpy()
    z_true = -obs["z_true_m"].to_numpy()
    rng = np.random.default_rng(100 + seed)
    sigma = np.where(rng.random(t.size) < 0.3, 0.03, 0.003)
    return t, z_true + rng.normal(0.0, sigma), sigma


def test_melt_fit_weighted_by_z_sigma_is_closer_to_the_truth_and_covers_it(synth):
    forcing, origin = synth
    truth = Truth(model="time-T")
    err_u, err_w, hits = [], [], 0
    n = 10
    for seed in range(n):
        t, z, sigma = _melt_series(forcing, origin, truth, seed)
        fu = fit_melt("time-T", forcing, t, z, uncertainty="covariance")
        fw = fit_melt("time-T", forcing, t, z, uncertainty="covariance", z_sigma_m=sigma)
        err_u.append(fu.values - truth.params())
        err_w.append(fw.values - truth.params())
        hits += np.abs(fw.values - truth.params()) < 2 * fw.stderr
    rms_u = np.sqrt(np.mean(np.square(err_u), axis=0))
    rms_w = np.sqrt(np.mean(np.square(err_w), axis=0))
    assert np.all(rms_w < 0.7 * rms_u), (rms_w, rms_u)
    assert np.all(hits >= 8), hits          # 2 sigma: 95 % expected, 10 seeds


def test_melt_fit_with_ar1_likelihood_takes_the_weights(synth):
    forcing, origin = synth
    truth = Truth(model="time-T")
    t, z, sigma = _melt_series(forcing, origin, truth, 0)
    fu = fit_melt("time-T", forcing, t, z, uncertainty="ar1")
    fw = fit_melt("time-T", forcing, t, z, uncertainty="ar1", z_sigma_m=sigma)
    assert fw.stderr_method.startswith("AR(1)")
    err_u = np.abs(fu.values - truth.params()) / truth.params()
    err_w = np.abs(fw.values - truth.params()) / truth.params()
    assert np.all(err_w < err_u + 0.02), (err_w, err_u)
    assert np.all(np.abs(fw.values - truth.params()) < 3 * fw.stderr)


@pytest.mark.parametrize("uncertainty", ["covariance", "ar1", "bootstrap"])
def test_melt_fit_with_equal_sigmas_is_the_unweighted_fit(synth, uncertainty):
    forcing, origin = synth
    t, z, _ = _melt_series(forcing, origin, Truth(model="time-T"), 2)
    kw = {"uncertainty": uncertainty, "bootstrap": 20, "seed": 1}
    fu = fit_melt("time-T", forcing, t, z, **kw)
    fw = fit_melt("time-T", forcing, t, z, z_sigma_m=np.full(t.size, 0.004), **kw)
    np.testing.assert_array_equal(fw.values, fu.values)
    np.testing.assert_array_equal(fw.stderr, fu.stderr)
    assert fw.aic == fu.aic and fw.rmse_m == fu.rmse_m


def test_tracks_ablation_carries_the_sigma_of_the_mean_over_the_cones(tmp_path):
    from dirtcone.weather.ablation import ablation_from_tracks

    rows = ["# z_ice_m: bare-ice lowering since the reference frame [m], positive down",
            "time,frame,cone,H_m,z_ice_m,H_sigma_m,z_ice_sigma_m"]
    for i in range(6):
        t = f"2019-06-0{i + 1}T12:00:00+00:00"
        rows.append(f"{t},f{i}.jpg,a,0.1,{0.05 * i:.3f},0.001,0.003")
        rows.append(f"{t},f{i}.jpg,b,0.1,{0.05 * i + 0.01:.3f},0.001,0.004")
    path = tmp_path / "tracks.csv"
    path.write_text("\n".join(rows) + "\n")
    ab = ablation_from_tracks(path)
    np.testing.assert_allclose(ab.z_ice_sigma_m, np.full(6, 0.0025))   # sqrt(9+16)/2 mm
    sub = ab.subset(np.arange(6) >= 2)
    assert sub.z_ice_sigma_m.size == sub.z_ice_m.size == 4
    # a row without its sigma: the series is unweighted
    rows[-1] = rows[-1].rsplit(",", 1)[0] + ",nan"
    path.write_text("\n".join(rows) + "\n")
    assert ablation_from_tracks(path).z_ice_sigma_m is None
