"""Melt models (Eqs. S-Qice, S-Qice2) and their fit: analytic cases, recovery, coverage, auto."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model.constants import L_FUS_J_M3
from dirtcone.model.insulation import temperature_factor_as_printed
from dirtcone.model.melt import (
    MeltForcing,
    ice_height_m,
    mean_phi_tilde,
    net_flux_W_m2,
    parse_model,
    temperature_factor,
)
from dirtcone.model.melt_fit import _Problem, fit_melt
from dirtcone.model.melt_select import select_melt_model
from dirtcone.weather.synthetic import Truth, synthetic_ablation, synthetic_station, truth_forcing


def _forcing(n=48, dt=1800.0, **kw):
    edges = np.arange(n + 1) * dt
    base = dict(shortwave_W_m2=np.full(n, 500.0), air_temperature_C=np.full(n, 5.0),
                wind_speed_m_s=np.full(n, 2.0), upwelling_shortwave_W_m2=np.full(n, 150.0))
    base.update(kw)
    return MeltForcing(edges_s=edges, **base)


@pytest.fixture(scope="module")
def synth():
    st = synthetic_station(seed=11, days=12.0)
    forcing, origin = truth_forcing(st, station_altitude_m=2600.0, site_altitude_m=2000.0)
    return forcing, origin


def _obs(forcing, origin, truth, seed=0, noise=0.005):
    obs = synthetic_ablation(forcing, origin, truth, seed=seed, noise_m=noise)
    t = (obs["time"] - origin).dt.total_seconds().to_numpy()
    # the fit works on heights: minus the lowering that synthetic_ablation gives
    return t, -obs["z_ice_m"].to_numpy(), -obs["z_true_m"].to_numpy()


def test_constant_flux_lowers_the_ice_linearly():
    f = _forcing()
    # Q = (1 - 0.3) 500 + 10 (5 - 0) = 400 W m-2
    q = net_flux_W_m2(parse_model("time-T"), f, [0.3, 10.0])
    np.testing.assert_allclose(q, 400.0)
    t = np.array([0.0, 3600.0, 86400.0])
    z = ice_height_m(parse_model("constant-T"), f, [0.3, 10.0], t, z0_m=1.0)
    np.testing.assert_allclose(z, 1.0 - 400.0 * t / L_FUS_J_M3)
    assert 1.0 - z[-1] == pytest.approx(0.11406, rel=1e-4)  # 11.4 cm a day
    # wind: h = 3.2 + 2.5 * 2 = 8.2; offset adds directly; measured albedo: 500 - 150
    q = net_flux_W_m2(parse_model("wind+offset+measured-albedo"), f, [3.2, 2.5, -30.0])
    np.testing.assert_allclose(q, 350.0 + 8.2 * 5.0 - 30.0)


def test_melt_only_where_the_net_flux_is_positive():
    n = 48
    hours = np.arange(n) * 0.5
    T = np.where((hours % 24) < 12, -8.0, 6.0)  # cold nights
    sw = np.where((hours % 24) < 12, 0.0, 400.0)
    f = _forcing(n=n, shortwave_W_m2=sw, air_temperature_C=T)
    model = parse_model("time-T")
    q = net_flux_W_m2(model, f, [0.4, 12.0])
    assert np.any(q < 0)
    t = f.edges_s
    z = ice_height_m(model, f, [0.4, 12.0], t)
    assert np.all(np.diff(z) <= 0)  # never refreezes
    expected = -np.concatenate(([0.0], np.cumsum(np.maximum(q, 0) * 1800.0))) / L_FUS_J_M3
    np.testing.assert_allclose(z, expected)
    # constant-T: the same forcing with <T> = -1 °C: the nights' negative flux is no melt
    zc = ice_height_m(parse_model("constant-T"), f, [0.4, 12.0], t)
    qc = 0.6 * sw + 12.0 * (-1.0)
    np.testing.assert_allclose(zc[-1], -np.sum(np.maximum(qc, 0) * 1800.0) / L_FUS_J_M3)
    # all cold and dark: no melt at all
    cold = _forcing(shortwave_W_m2=np.zeros(48), air_temperature_C=np.full(48, -3.0))
    assert np.all(ice_height_m(model, cold, [0.3, 10.0], cold.edges_s) == 0.0)


@pytest.mark.parametrize("name", ["constant-T", "time-T", "wind", "time-T+offset",
                                  "wind+measured-albedo"])
def test_jacobian_matches_finite_differences(synth, name):
    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, Truth(model="time-T"))
    model = parse_model(name)
    start = {"alpha_ice": 0.3, "h_eff_W_m2K": 12.0, "h0_W_m2K": 4.0, "beta_J_m3K": 2.0,
             "offset_W_m2": -10.0}
    p = np.array([0.1] + [start[k] for k in model.param_names])
    prob = _Problem(model, forcing, t, z, 5.0, 0.0, L_FUS_J_M3)
    _, jac = prob.predict(p)
    for k in range(p.size):
        h = 1e-6 * max(1.0, abs(p[k]))
        up, dn = p.copy(), p.copy()
        up[k] += h
        dn[k] -= h
        fd = (prob.predict(up)[0] - prob.predict(dn)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, k], fd, rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("truth", [Truth(model="constant-T"), Truth(model="time-T"),
                                   Truth(model="wind"),
                                   Truth(model="time-T+offset", offset_W_m2=-25.0)])
def test_noise_free_fit_recovers_the_truth(synth, truth):
    forcing, origin = synth
    t, _, z_true = _obs(forcing, origin, truth)
    fit = fit_melt(truth.model, forcing, t, z_true + 0.3)  # any datum
    np.testing.assert_allclose(fit.values, truth.params(), rtol=1e-5, atol=1e-6)
    assert fit.rmse_m < 1e-7
    assert fit.z0_m == pytest.approx(0.3, abs=1e-6)


def test_temperature_factor_and_phi_tilde_use_the_insulation_functions(synth):
    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, Truth(model="constant-T"), noise=0.0)
    fit = fit_melt("constant-T", forcing, t, z)
    tf, _ = temperature_factor(fit, forcing, t[0], t[-1])
    # TF = h_eff / L_fus * rho_ice / rho_water per day in mm: 14.8 W/m2/K -> 3.83 (rho_ice = 907)
    assert tf == pytest.approx(14.8 / (334e3 * 1000) * 86400 * 1e3, rel=1e-5)
    assert tf == pytest.approx(3.83, abs=0.01)
    # the supplement's printed formula inverts the density ratio (4.65, close to its 4.7)
    assert float(temperature_factor_as_printed(14.8)) == pytest.approx(4.65, abs=0.01)
    phi = mean_phi_tilde(fit, forcing, t[0], t[-1])
    phi_mean = forcing.mean(forcing.shortwave_W_m2, t[0], t[-1])
    T_mean = forcing.mean(forcing.air_temperature_C, t[0], t[-1])
    assert phi == pytest.approx(phi_mean / (14.8 * T_mean), rel=1e-5)


def test_constant_T_with_offset_cannot_be_identified(synth):
    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, Truth(model="constant-T"))
    # with a constant temperature, h_eff <T> and the offset are the same constant flux
    with pytest.warns(DirtconeWarning, match="cannot be separated"):
        fit = fit_melt("constant-T+offset", forcing, t, z)
    assert any("cannot be separated" in w for w in fit.warnings)


def test_bad_model_and_bad_observations(synth):
    forcing, _ = synth
    with pytest.raises(ModelDomainError, match="unknown melt model 'windy'"):
        parse_model("windy")
    with pytest.raises(ModelDomainError, match="not covered by the forcing"):
        fit_melt("time-T", forcing, [-100.0, 1, 2, 3, 4, 5], np.zeros(6))
    with pytest.raises(ModelDomainError, match="needs at least"):
        fit_melt("wind", forcing, [1.0, 2.0, 3.0], np.zeros(3))
    nowind = MeltForcing(forcing.edges_s, forcing.shortwave_W_m2, forcing.air_temperature_C)
    with pytest.raises(ModelDomainError, match="needs wind_speed"):
        fit_melt("wind", nowind, np.arange(1, 10) * 3600.0, -np.arange(9) * 0.01)


# ------------------------------------------------------------------ real forcing


def _real_forcing(shared_dir, tmp_path):
    from dirtcone.weather.ablation import Ablation
    from dirtcone.weather.forcing import forcing_from_weather
    from dirtcone.weather.station import load_weather

    dat = shared_dir / "data/aws/hintereisferner_2018/008_station_hintereis_lf_toa5_cr3000_a_1.dat"
    site = tmp_path / "site.toml"
    site.write_text(f'[site]\naltitude_m = 2600.0\n[weather]\nfile = "{dat}"\n'
                    f'station_altitude_m = 2880.0\n')
    ds = load_weather(site)
    times = np.arange("2018-08-01T06:00", "2018-08-10T06:00", np.timedelta64(1, "h"),
                      dtype="datetime64[ns]")
    abl = Ablation(path="synthetic", times=times, z_ice_m=np.zeros(times.size),
                   lines=np.arange(times.size) + 2)
    forcing, origin, notes = forcing_from_weather(ds, abl)
    t = (times - origin).astype(np.int64) / 1e9
    return forcing, t, notes


@pytest.mark.shared
@pytest.mark.parametrize("truth", [Truth(model="constant-T"), Truth(model="time-T"),
                                   Truth(model="wind")])
def test_fit_on_real_forcing_recovers_alpha_and_h_eff_within_2_sigma(shared_dir, tmp_path,
                                                                     truth):
    forcing, t, notes = _real_forcing(shared_dir, tmp_path)
    assert any("filled 17 samples of surface_downwelling" in n for n in notes)
    model = parse_model(truth.model)
    T_mean = forcing.mean(forcing.air_temperature_C, t[0], t[-1])
    z_true = ice_height_m(model, forcing, truth.params(), t, T_mean_C=T_mean)
    rng = np.random.default_rng(42)
    z = z_true + rng.normal(0.0, 0.01, t.size)  # a tracker's +- 1 cm
    fit = fit_melt(model, forcing, t, z, cv_groups=(t // 86400).astype(int))
    for name, value in zip(fit.param_names, truth.params(), strict=True):
        est, se = fit.param(name)
        assert abs(est - value) < 2 * se, (name, est, se, value)
        assert se < 0.5 * abs(value)  # and the uncertainty is informative
    h, h_se = fit.mean_h_eff_W_m2K(forcing, t[0], t[-1])
    u_mean = forcing.mean(forcing.wind_speed_m_s, t[0], t[-1])
    h_true = truth.h_eff_W_m2K if not model.wind else truth.h0_W_m2K + truth.beta_J_m3K * u_mean
    assert abs(h - h_true) < 2 * h_se
    assert fit.cv_rmse_m == pytest.approx(0.01, rel=0.3)


# ------------------------------------------------------------------ coverage and auto


@pytest.mark.slow
def test_one_sigma_intervals_cover_the_truth_about_68_percent(synth):
    forcing, origin = synth
    truth = Truth(model="time-T")
    _, _, z_true = _obs(forcing, origin, truth)
    t, _, _ = _obs(forcing, origin, truth)
    n_seeds = 300
    hits = np.zeros(2)
    rng = np.random.default_rng(2024)
    for _ in range(n_seeds):
        z = z_true + rng.normal(0.0, 0.005, t.size)
        fit = fit_melt("time-T", forcing, t, z, uncertainty="covariance")
        hits += np.abs(fit.values - truth.params()) < fit.stderr
    coverage = hits / n_seeds
    # binomial sd at 68 % over 300 draws: 2.7 %
    assert np.all((coverage > 0.60) & (coverage < 0.76)), coverage


@pytest.mark.slow
def test_block_bootstrap_covers_the_truth_with_autocorrelated_errors(synth):
    forcing, origin = synth
    truth = Truth(model="time-T")
    t, _, z_true = _obs(forcing, origin, truth)
    rng = np.random.default_rng(7)
    n_seeds, hits_boot, hits_cov = 120, np.zeros(2), np.zeros(2)
    for seed in range(n_seeds):
        e = np.empty(t.size)
        e[0] = 0.0
        shocks = rng.normal(0.0, 0.005 * np.sqrt(1 - 0.8 ** 2), t.size)
        for i in range(1, t.size):  # AR(1) errors, as a drifting tracker makes
            e[i] = 0.8 * e[i - 1] + shocks[i]
        fit = fit_melt("time-T", forcing, t, z_true + e, bootstrap=60, seed=seed,
                       uncertainty="bootstrap")   # (auto: the AR(1) likelihood)
        assert fit.stderr_method.startswith("block bootstrap")
        hits_boot += np.abs(fit.values - truth.params()) < fit.stderr
        hits_cov += np.abs(fit.values - truth.params()) < fit.stderr_covariance
    # the naive covariance intervals are too narrow; the bootstrap's are wider and cover more
    assert np.all(hits_boot >= hits_cov)
    # measured 0.58 (binomial sd 0.045; the covariance's 0.33); blocks chosen by the
    # autocorrelation's decay alone gave 0.51 and fail here
    assert np.all(hits_boot / n_seeds > 0.52), (hits_boot / n_seeds, hits_cov / n_seeds)


@pytest.mark.parametrize("truth, expected", [
    (Truth(model="constant-T"), "constant-T"),
    (Truth(model="wind", h0_W_m2K=3.2, beta_J_m3K=2.5), "wind"),
])
def test_auto_picks_no_more_model_than_the_data_support(synth, truth, expected):
    # (a time-T truth is told apart from constant-T in about 80 % of noise draws over 12
    # days; the one-SE rule then prefers the simpler constant-T, as it should)
    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, truth, seed=5)
    groups = (t // 86400).astype(int)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # (the station's sensor sees albedo 0.25, the truth's ice has 0.32: the
        # +measured-albedo candidates fit another surface; see test_melt_physical.py)
        sel = select_melt_model(forcing, t, z, groups, bootstrap=20,
                                candidates=("constant-T", "time-T", "wind"))
    assert sel.chosen.model.name == expected, sel.reason
    assert expected in sel.reason
    assert [c.model.name for c in sel.candidates] == ["constant-T", "time-T", "wind"]
    assert all(c.cv_rmse_m is not None for c in sel.candidates)


@pytest.mark.slow
@pytest.mark.parametrize("truth, expected", [
    (Truth(model="constant-T"), "constant-T"),
    (Truth(model="wind", h0_W_m2K=3.2, beta_J_m3K=2.5), "wind"),
])
def test_auto_picks_the_truths_model_over_ten_noise_seeds(synth, truth, expected):
    forcing, origin = synth
    picks = []
    for seed in range(10):
        t, z, _ = _obs(forcing, origin, truth, seed=100 + seed)
        sel = select_melt_model(forcing, t, z, (t // 86400).astype(int), bootstrap=0,
                                candidates=("constant-T", "time-T", "wind"))
        picks.append(sel.chosen.model.name)
    assert picks == [expected] * 10, picks


def test_measured_albedo_replaces_the_fitted_one(synth):
    forcing, origin = synth
    # the synthetic station's sensor sees albedo 0.25; a truth with the same ice albedo
    t, _, z_true = _obs(forcing, origin, Truth(model="time-T", alpha_ice=0.25))
    fit = fit_melt("time-T+measured-albedo", forcing, t, z_true)
    assert fit.param_names == ("h_eff_W_m2K",)
    assert fit.values[0] == pytest.approx(14.8, rel=1e-5)
    with pytest.raises(ModelDomainError, match="needs the upwelling shortwave"):
        fit_melt("time-T+measured-albedo", MeltForcing(
            forcing.edges_s, forcing.shortwave_W_m2, forcing.air_temperature_C), t, z_true)


def test_auto_says_when_it_excludes_a_model_it_cannot_identify(synth):
    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, Truth(model="time-T"), seed=3)
    # a steady wind: h0 + beta u is one constant, the wind model's parameters collapse
    steady = MeltForcing(forcing.edges_s, forcing.shortwave_W_m2, forcing.air_temperature_C,
                         wind_speed_m_s=np.full(forcing.shortwave_W_m2.size, 3.0))
    sel = select_melt_model(steady, t, z, (t // 86400).astype(int), bootstrap=0)
    wind = next(c for c in sel.candidates if c.model.name == "wind")
    assert any("cannot be separated" in w for w in wind.warnings)
    assert sel.chosen.model.name != "wind"
    assert "; excluded wind (parameters cannot be separated by these data)" in sel.reason


def test_cv_error_and_its_standard_error_pool_the_same_observations(synth):
    # days with very different numbers of observations: the RMSE weighs each observation
    # equally, and so must its standard error (an independent re-computation)
    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, Truth(model="time-T"), seed=4)
    day = (t // 86400).astype(int)
    keep = (day % 3 != 0) | (np.arange(t.size) % 4 == 0)  # every third day sparse
    t, z, day = t[keep], z[keep], day[keep]
    fit = fit_melt("time-T", forcing, t, z, cv_groups=day, uncertainty="covariance")
    sums, counts = [], []
    model = parse_model("time-T")
    for d in np.unique(day):
        test = day == d
        f = fit_melt(model, forcing, t[~test], z[~test], uncertainty="covariance")
        pred = ice_height_m(model, forcing, f.values, t[test], z0_m=f.z0_m)
        sums.append(float(((pred - z[test]) ** 2).sum()))
        counts.append(int(test.sum()))
    sums, counts = np.array(sums), np.array(counts)
    mse = sums.sum() / counts.sum()
    assert fit.cv_rmse_m == pytest.approx(np.sqrt(mse), rel=1e-5)
    w = counts / counts.sum()
    g = sums.size
    se_mse = np.sqrt(g / (g - 1) * np.sum((w * (sums / counts - mse)) ** 2))
    assert fit.cv_rmse_se_m == pytest.approx(se_mse / (2 * np.sqrt(mse)), rel=1e-4)
    # equal groups: the plain standard error of the per-group means
    from dirtcone.model._regression import cv_rmse_and_se

    per = np.array([1.0, 2.0, 4.0, 3.0])
    _, se = cv_rmse_and_se(per * 5, np.full(4, 5))
    assert se * 2 * np.sqrt(per.mean()) == pytest.approx(per.std(ddof=1) / 2)


@pytest.mark.parametrize("name", ["constant-T", "time-T", "wind", "time-T+offset"])
def test_fast_refits_agree_with_the_trust_region_solver(synth, name):
    from dirtcone.model.melt_fit import _BOUNDS, _refit, _solve

    forcing, origin = synth
    t, z, _ = _obs(forcing, origin, Truth(model="wind"), seed=9)
    model = parse_model(name)
    fit = fit_melt(model, forcing, t, z, uncertainty="covariance")
    prob = _Problem(model, forcing, t, z, fit.T_mean_C, 0.0, L_FUS_J_M3)
    lo = np.array([-np.inf] + [_BOUNDS[n][0] for n in model.param_names])
    hi = np.array([np.inf] + [_BOUNDS[n][1] for n in model.param_names])
    p_hat = np.concatenate(([fit.z0_m], fit.values))
    day = (t // 86400).astype(int)
    rng = np.random.default_rng(0)
    cases = [(z, np.flatnonzero(day != d)) for d in (0, 5, 11)]
    cases += [(fit.fitted_m + rng.permutation(fit.residuals_m), None)]  # a bootstrap draw
    for zz, rows in cases:
        ref = _solve(prob, p_hat, lo, hi, zz, rows)
        fast = _refit(prob, p_hat, lo, hi, zz, rows)
        np.testing.assert_allclose(fast, ref, rtol=1e-6, atol=1e-9)

    def cost(p, zz):
        r = prob.predict(p)[0] - zz
        return float(r @ r)

    # far from the start (little melt: alpha near or at its bound, the melt set changes):
    # never worse than the trust-region run (which can stall a hair short at a kink)
    zz = 0.05 * z
    ref = _solve(prob, p_hat, lo, hi, zz, None)
    fast = _refit(prob, p_hat, lo, hi, zz, None)
    assert cost(fast, zz) <= cost(ref, zz) * (1 + 1e-9)
    np.testing.assert_allclose(fast, ref, rtol=0.01, atol=1e-4)
