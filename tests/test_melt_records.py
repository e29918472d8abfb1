"""<Phi~>'s propagated uncertainty, and melt_fit.json as a typed record."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.model.melt import MeltForcing, mean_phi_tilde, mean_phi_tilde_with_stderr
from dirtcone.pipeline.melt_job import MeltFitRecord


class _Fit:
    """What <Phi~> reads of a melt fit: its <h_eff> and standard error."""

    def __init__(self, h, h_se):
        self.h, self.h_se = h, h_se

    def mean_h_eff_W_m2K(self, forcing, t0, t1):
        return self.h, self.h_se


def _forcing(days, rng=None, spread=0.0, correlation=0.0):
    """Hourly forcing: the same daily cycle, each day's shortwave and temperature scaled by
    random factors of their own (1 + spread * N(0, 1)), correlated by ``correlation``
    across the two; without ``rng`` every day is the same."""
    n = 24 * days
    hour = np.arange(n) % 24
    day = np.arange(n) // 24
    if rng is None:
        f_sw = f_T = np.ones(days)
    else:
        a, b = rng.standard_normal((2, days))
        f_sw = 1.0 + spread * a
        f_T = 1.0 + spread * (correlation * a + math.sqrt(1.0 - correlation ** 2) * b)
    sw = np.clip(800.0 * np.sin(np.pi * (hour - 5) / 14), 0, None) * f_sw[day]
    T = (4.0 + 3.0 * np.sin(np.pi * (hour - 8) / 12)) * f_T[day]
    return MeltForcing(edges_s=np.arange(n + 1) * 3600.0, shortwave_W_m2=sw,
                       air_temperature_C=T)


def test_phi_tilde_with_identical_days_carries_only_the_h_eff_error():
    f = _forcing(6)
    est = mean_phi_tilde_with_stderr(_Fit(15.0, 0.6), f, 0.0, 6 * 86400.0)
    assert est.value == pytest.approx(mean_phi_tilde(_Fit(15.0, 0.6), f, 0.0, 6 * 86400.0))
    assert est.contributions["station"] == pytest.approx(0.0, abs=1e-12)
    # d<Phi~>/<Phi~> = -dh/h: 4 % of h is 4 % of <Phi~>
    assert est.stderr == pytest.approx(0.04 * est.value, rel=1e-9)
    assert est.n_days == 6


#: bootstrap draws: the Monte Carlo error of their standard deviation is 1/sqrt(2 N)
BOOTSTRAP_DRAWS = 20_000


# independent days of shortwave and temperature, and days where the two go together
# (there the covariance term and its sign matter: dropping it changes the answer by 40 %,
# flipping its sign by 70 %)
@pytest.mark.parametrize("correlation", [0.0, 0.5])
def test_phi_tilde_station_part_matches_a_bootstrap_over_days(correlation):
    rng = np.random.default_rng(5)
    days = 30
    f = _forcing(days, rng, spread=0.25, correlation=correlation)
    est = mean_phi_tilde_with_stderr(_Fit(15.0, 0.0), f, 0.0, days * 86400.0)
    # the bootstrap: resample whole days, recompute <Phi~> = <SW> / (h <T>) (T_ice = 0 C)
    sw_d = f.shortwave_W_m2.reshape(days, 24).mean(axis=1)
    T_d = f.air_temperature_C.reshape(days, 24).mean(axis=1)
    k = rng.integers(0, days, (BOOTSTRAP_DRAWS, days))
    draws = sw_d[k].mean(axis=1) / (15.0 * T_d[k].mean(axis=1))
    # a bootstrap's variance is the sample's over D (ddof 0), the estimate's over D - 1
    boot = float(np.std(draws)) * math.sqrt(days / (days - 1))
    # the tolerance: 4 x the bootstrap's Monte Carlo error, plus the first-order
    # propagation's own error, of the order of the means' squared relative spread
    cv2 = (np.std(sw_d) / sw_d.mean()) ** 2 / days + (np.std(T_d) / T_d.mean()) ** 2 / days
    rel = 4.0 / math.sqrt(2.0 * BOOTSTRAP_DRAWS) + 2.0 * cv2
    assert boot > 1e-3 * est.value                   # a real spread, not round-off
    assert est.contributions["station"] == pytest.approx(boot, rel=rel)
    assert est.stderr == pytest.approx(est.contributions["station"])


def test_phi_tilde_of_a_single_day_has_no_station_part():
    est = mean_phi_tilde_with_stderr(_Fit(15.0, 0.3), _forcing(1), 0.0, 86400.0)
    assert math.isnan(est.contributions["station"])
    assert est.stderr == pytest.approx(est.contributions["h_eff"])


def _document(**over):
    doc = {"model": "constant-T", "rmse_m": 0.004,
           "params": {"alpha_ice": {"value": 0.32, "stderr": 0.01},
                      "h_eff_W_m2K": {"value": 15.0, "stderr": 0.3}},
           "h_eff_mean_W_m2K": {"value": 15.0, "stderr": 0.3},
           "phi_tilde_mean": 2.4, "phi_tilde_mean_stderr": 0.1, "warnings": ["w"]}
    doc.update(over)
    return doc


def test_melt_fit_record_round_trips_and_gives_the_cone_its_inputs(tmp_path):
    rec = MeltFitRecord(_document())
    rec.to_json(tmp_path / "melt_fit.json")
    back = MeltFitRecord.read(tmp_path / "melt_fit.json")
    assert back.document == rec.document
    assert back.alpha_ice.value == 0.32 and back.phi_tilde_mean.stderr == 0.1
    inputs = back.cone_inputs(lambda_W_mK=0.9, alpha_dirt=0.2)
    assert inputs.known == {"alpha_ice": 0.32, "phi_tilde": 2.4, "delta_m": 0.9 / 15.0}
    assert inputs.sigma == pytest.approx({"alpha_ice": 0.01, "phi_tilde": 0.1,
                                          "delta_m": 0.9 / 15.0 * 0.3 / 15.0})
    lab = back.cone_inputs(lambda_W_mK=0.9)            # no alpha_dirt: no solar inputs
    assert set(lab.known) == {"delta_m"} and set(lab.sigma) == {"delta_m"}
    assert any("no solar correction" in n for n in lab.notes)


def test_melt_fit_record_of_a_measured_albedo_model_uses_the_station_albedo():
    doc = _document(params={"h_eff_W_m2K": {"value": 15.0, "stderr": 0.3}},
                    effective_albedo={"value": 0.4, "source": "station"})
    rec = MeltFitRecord(doc)
    assert rec.alpha_ice is None and rec.effective_albedo == 0.4
    assert rec.cone_inputs(lambda_W_mK=None, delta_m=0.05, alpha_dirt=0.2).known == {
        "alpha_ice": 0.4, "phi_tilde": 2.4}


def test_cones_summary_record_reads_what_the_cone_analysis_wrote(tmp_path):
    from dirtcone.model.analysis import ConeObservations, analyse_cone
    from dirtcone.model.cone import ConeParameters, cone_curve
    from dirtcone.pipeline.cone_job import ConesSummaryRecord, fitted_cone_summary

    p = ConeParameters(geometry="3d", R0_m=0.26, e_t0_m=0.10, theta0_deg=55.0,
                       theta_deg=49.0, A=0.6, delta_m=0.05, V0_m3=0.019, f=1.4)
    z = np.linspace(0.0, 1.0, 30)
    H = cone_curve(p, z).H_m + np.random.default_rng(0).normal(0, 0.002, z.size)
    a = analyse_cone(p.replace(f=1.0), name="c2", fit="f", sigmas={"V0_m3": 0.004},
                     obs=ConeObservations(z, H, time_utc=[f"t{i}" for i in range(z.size)]),
                     propagate_inputs=True, band_samples=20)
    ConesSummaryRecord({"cones": {"c2": fitted_cone_summary(a)}, "errors": {},
                        "notes": ["n"]}).to_json(tmp_path / "cones_summary.json")
    rec = ConesSummaryRecord.read(tmp_path / "cones_summary.json").cones["c2"]
    assert rec.fit.name == "f" and rec.fit.value == a.fit.value
    assert rec.fit.stderr == a.propagation.stderr_total
    assert rec.fit.stderr_inputs["V0_m3"] == a.propagation.contributions["V0_m3"]
    assert rec.n_observed == z.size and rec.H_inf_m == a.curve.state.H_inf_m
    assert rec.band_sigmas == {"V0_m3": 0.004, "f": a.fit.stderr}
