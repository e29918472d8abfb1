"""Models a station supports (issue #23): the threshold index (Pellicciotti 2005), the
energy offset, the surface energy balance; the cone model's inputs mapped from each; the
PROMICE reader on the real KPC_L file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dirtcone.model.melt import (
    THRESHOLD_C,
    MeltForcing,
    ice_height_m,
    mean_phi_tilde,
    net_flux_W_m2,
    non_solar_flux,
    parse_model,
)
from dirtcone.model.melt_fit import fit_melt
from dirtcone.model.melt_seb import (
    saturation_vapour_pressure_hPa,
    stability_factor,
    surface_temperature_C,
    turbulent_flux_W_m2,
)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "aws" / \
    "promice_kpcl_2019_2022"


def _forcing(n=24 * 6, seed=0):
    rng = np.random.default_rng(seed)
    hours = np.arange(n)
    sw = np.clip(400 * np.sin(2 * np.pi * (hours % 24 - 6) / 24), 0, None)
    T = 2.0 + 3.0 * np.sin(2 * np.pi * (hours % 24 - 9) / 24) + rng.normal(0, 0.5, n)
    lw = -40.0 + 10 * rng.standard_normal(n)
    turb = 8.0 * np.clip(T, 0, None) * (1 + 0.3 * rng.standard_normal(n))
    return MeltForcing(edges_s=np.arange(n + 1) * 3600.0, shortwave_W_m2=sw,
                       air_temperature_C=T, wind_speed_m_s=np.full(n, 3.0),
                       upwelling_shortwave_W_m2=0.35 * sw, net_longwave_W_m2=lw,
                       turbulent_W_m2=turb)


def test_threshold_model_has_no_melt_at_or_below_the_threshold():
    f = _forcing()
    q = net_flux_W_m2(parse_model("time-T+threshold"), f, [0.3, 10.0])
    cold = f.air_temperature_C <= THRESHOLD_C
    assert np.all(q[cold] == 0.0) and np.all(q[~cold] != 0.0)
    assert parse_model("time-T+threshold").name == "time-T+threshold"
    with pytest.raises(ValueError, match="threshold"):
        parse_model("constant-T+threshold")


def test_seb_flux_and_its_fit_recover_the_truth():
    f = _forcing()
    model = parse_model("seb")
    assert model.param_names == ("alpha_ice", "turbulent_factor")
    q = net_flux_W_m2(model, f, [0.4, 1.3])
    np.testing.assert_allclose(q, 0.6 * f.shortwave_W_m2 + f.net_longwave_W_m2
                               + 1.3 * f.turbulent_W_m2)
    t = np.arange(6, f.edges_s.size - 1, 2) * 3600.0
    z = ice_height_m(model, f, [0.4, 1.3], t)
    fit = fit_melt("seb", f, t, z + np.random.default_rng(1).normal(0, 1e-4, t.size),
                   uncertainty="covariance")
    np.testing.assert_allclose(fit.values, [0.4, 1.3], atol=0.02)
    # the mapping: D = c <H + LE> + <LW_net>, the offset the net longwave
    d, d_se, offset = non_solar_flux(fit, f, t[0], t[-1])
    lw = f.mean(f.net_longwave_W_m2, t[0], t[-1])
    turb = f.mean(f.turbulent_W_m2, t[0], t[-1])
    assert offset == pytest.approx(lw)
    assert d == pytest.approx(fit.values[1] * turb + lw)
    h, _ = fit.mean_h_eff_W_m2K(f, t[0], t[-1])
    dT = f.mean(f.air_temperature_C, t[0], t[-1])
    assert h * dT + offset == pytest.approx(d)
    assert d_se > 0


def test_offset_folds_into_the_non_solar_flux_of_phi_tilde():
    f = _forcing()
    t = np.arange(6, f.edges_s.size - 1, 2) * 3600.0
    z = ice_height_m(parse_model("time-T+offset"), f, [0.3, 12.0, -20.0], t)
    fit = fit_melt("time-T+offset", f, t, z, uncertainty="covariance")
    _, h, o = fit.values
    d, _, offset = non_solar_flux(fit, f, t[0], t[-1])
    dT = f.mean(f.air_temperature_C, t[0], t[-1])
    assert offset == pytest.approx(o) and d == pytest.approx(h * dT + o)
    assert mean_phi_tilde(fit, f, t[0], t[-1]) == pytest.approx(
        f.mean(f.shortwave_W_m2, t[0], t[-1]) / (h * dT + o))


def test_turbulent_fluxes_against_hand_values():
    # neutral (T_a = T_s): no sensible flux; saturation at 0 °C over ice 6.112 hPa
    assert saturation_vapour_pressure_hPa(0.0) == pytest.approx(6.1121)
    assert surface_temperature_C(315.6) == 0.0 and surface_temperature_C(280.0) < -5
    assert stability_factor(0.0) == 1.0 and stability_factor(0.25) == 0.0
    assert stability_factor(0.1) == pytest.approx(0.25)
    H, LE = turbulent_flux_W_m2(0.0, 100.0, 1000.0, 5.0, 0.0)
    assert H == pytest.approx(0.0, abs=1e-9) and LE == pytest.approx(0.0, abs=0.5)
    # 5 K warmer air, 5 m/s, 2 m, z0 1 mm: rho c_p C u dT f by hand
    H, _ = turbulent_flux_W_m2(5.0, 80.0, 1000.0, 5.0, 0.0)
    rho = 1000e2 / (287.05 * 278.15)
    C = 0.16 / math.log(2000.0) ** 2
    Ri = 9.81 * 2.0 * 5.0 / (278.15 * 25.0)
    assert H == pytest.approx(rho * 1005 * C * 5.0 * 5.0 * (1 - 5 * Ri) ** 2, rel=1e-9)


@pytest.mark.shared
@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared is absent")
def test_promice_reader_converts_the_logger_values():
    from dirtcone.weather.readers import read_promice_tx

    ds = read_promice_tx(SHARED / "kpc_l_transmitted_hourly.txt",
                         columns={"distance_to_surface": "z_pt"})
    first = ds.isel(time=0)
    # line 1: dsr 186.3, usr 70.72, dlr -114.8, ulr -14.36, t_rad 2.668 (coefficients
    # 12.2, 11.15, 10.28, 8.24)
    emission = 5.67e-8 * (2.668 + 273.15) ** 4
    assert float(first["surface_downwelling_shortwave_flux_in_air"]) == pytest.approx(
        186.3 * 10 / 12.2)
    assert float(first["surface_upwelling_shortwave_flux_in_air"]) == pytest.approx(
        70.72 * 10 / 11.15)
    assert float(first["surface_downwelling_longwave_flux_in_air"]) == pytest.approx(
        -114.8 * 10 / 10.28 + emission)
    assert float(first["surface_upwelling_longwave_flux_in_air"]) == pytest.approx(
        -14.36 * 10 / 8.24 + emission)
    assert float(first["air_temperature"]) == 1.954 and int(first["source_line"]) == 2
    z = ds["distance_to_surface"].dropna("time")
    # the transducer's depth: 0.3999 * 2.5 * 998/1092 per raw unit, about 15 m in 2019
    assert 12.0 < float(z.isel(time=0)) < 17.0
    assert str(ds["time"].values[-1])[:10] == "2022-08-07"
