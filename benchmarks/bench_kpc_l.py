"""The melt models on a real on-ice station: PROMICE KPC_L (NE Greenland, 370 m), three
bare-ice seasons 2020-2022 (issue #23).

For each season (its bare-ice window: the longest run of June-August days whose daily
albedo is below 0.45), the station's pressure-transducer ablation (``z_pt``, its depth in
the ice) is fitted by each model; the table gives the parameters with their 1-sigma, the
leave-one-day-out CV RMSE, the measured albedo, ``auto``'s choice, and the transfer
error: each season's fit predicting the other seasons (only the datum z0 refitted).

    python benchmarks/bench_kpc_l.py [--data ../shared/data/aws/promice_kpcl_2019_2022]
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import numpy as np

from dirtcone.errors import DirtconeWarning
from dirtcone.model.melt import ice_height_m, measured_albedo, parse_model
from dirtcone.model.melt_fit import fit_melt
from dirtcone.model.melt_select import select_melt_model
from dirtcone.weather.ablation import ablation_from_sensor
from dirtcone.weather.forcing import forcing_from_weather, obs_seconds
from dirtcone.weather.site import load_site
from dirtcone.weather.station import load_weather

MODELS = ("constant-T", "time-T", "wind", "time-T+threshold", "time-T+offset",
          "constant-T+measured-albedo", "time-T+measured-albedo", "wind+measured-albedo",
          "time-T+threshold+measured-albedo", "time-T+offset+measured-albedo", "seb",
          "seb+measured-albedo")
SITE = """[site]
altitude_m = 370.0
name = "kpc_l"
latitude_deg = 79.91
longitude_deg = -24.08

[weather]
file = "{file}"
format = "promice"
station_altitude_m = 370.0

[melt]
ablation_column = "z_pt"
ablation_sensor = "depth"
"""


def bare_ice_window(ds, year: int, max_albedo: float = 0.45) -> tuple[str, str]:
    """The longest run of June-August days of ``year`` with a daily albedo below
    ``max_albedo`` (sum SW_out / sum SW_in) and complete records."""
    sub = ds.sel(time=slice(f"{year}-06-01", f"{year}-08-31"))
    day = sub["time"].dt.floor("D")
    sw_in = sub["surface_downwelling_shortwave_flux_in_air"].groupby(day).sum()
    sw_out = sub["surface_upwelling_shortwave_flux_in_air"].groupby(day).sum()
    n = sub["air_temperature"].groupby(day).count()
    ok = ((sw_out / sw_in) < max_albedo) & (n >= 24)
    days, good = ok["floor"].values, ok.values
    best, run = (0, 0), [0, 0]
    for i, g in enumerate(good):
        if g:
            run = [run[0] if i and good[i - 1] else i, i]
            if run[1] - run[0] > best[1] - best[0]:
                best = tuple(run)
    return str(days[best[0]])[:10], str(days[best[1]] + np.timedelta64(1, "D"))[:10]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared"
                                              / "data" / "aws" / "promice_kpcl_2019_2022"))
    args = parser.parse_args()
    data = Path(args.data)
    with tempfile.TemporaryDirectory() as tmp:
        site_path = Path(tmp) / "site.toml"
        site_path.write_text(SITE.format(file=data / "kpc_l_transmitted_hourly.txt"))
        site = load_site(site_path)
        ds = load_weather(site)
    seasons = {}
    for year in (2020, 2021, 2022):
        w0, w1 = bare_ice_window(ds, year)
        sub = ds.sel(time=slice(w0, w1))
        ab, notes = ablation_from_sensor(sub, site.sensor)
        forcing, origin, fnotes = forcing_from_weather(sub, ab)
        t = obs_seconds(ab, origin)
        groups = ab.times.astype("datetime64[D]").astype(np.int64)
        alb = measured_albedo(forcing, t[0], t[-1])
        seasons[year] = dict(window=(w0, w1), forcing=forcing, t=t, z=-ab.z_ice_m,
                             groups=groups, albedo=alb, notes=notes + fnotes)
        print(f"{year}: {w0} to {w1}, {t.size} readings, lowering "
              f"{ab.z_ice_m[-1] - ab.z_ice_m[0]:.2f} m, <T_air> "
              f"{forcing.mean(forcing.air_temperature_C, t[0], t[-1]):.2f} °C, measured "
              f"albedo {alb[0]:.3f} +- {alb[1]:.3f}; means over it: SW_in "
              f"{forcing.mean(forcing.shortwave_W_m2, t[0], t[-1]):.0f}, LW_net "
              f"{forcing.mean(forcing.net_longwave_W_m2, t[0], t[-1]):.0f}, H + LE (bulk) "
              f"{forcing.mean(forcing.turbulent_W_m2, t[0], t[-1]):.0f}, melt "
              f"{(ab.z_ice_m[-1] - ab.z_ice_m[0]) * 303e6 / (t[-1] - t[0]):.0f} W m-2; "
              f"{'; '.join(notes + fnotes) or 'no notes'}")
    fits = {}
    print("\n| season | model | parameters (1 sigma) | RMSE cm | CV RMSE cm | at bound |")
    print("|---|---|---|---|---|---|")
    for year, s in seasons.items():
        for name in MODELS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DirtconeWarning)
                f = fit_melt(name, s["forcing"], s["t"], s["z"], cv_groups=s["groups"],
                             uncertainty="auto", bootstrap=0)
            fits[year, name] = f
            params = ", ".join(f"{n.split('_')[0]} {v:.3g} ± {e:.2g}" for n, v, e in
                               zip(f.param_names, f.values, f.stderr, strict=True))
            print(f"| {year} | {name} | {params} | {f.rmse_m * 100:.2f} | "
                  f"{f.cv_rmse_m * 100:.2f} ± {f.cv_rmse_se_m * 100:.2f} | "
                  f"{', '.join(f.at_bound) or '–'} |")
    print("\nauto's choice per season:")
    for year, s in seasons.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DirtconeWarning)
            sel = select_melt_model(s["forcing"], s["t"], s["z"], s["groups"], bootstrap=0)
        print(f"  {year}: {sel.chosen.model.name}: {sel.reason}")
    print("\ntransfer RMSE [cm] (fitted on the row's season, predicting the column's; z0 "
          "refitted):")
    years = list(seasons)
    print("| model | " + " | ".join(f"{a}->{b}" for a in years for b in years if a != b)
          + " | mean |")
    print("|---|" + "---|" * (len(years) * (len(years) - 1) + 1))
    for name in MODELS:
        errs = []
        for a in years:
            for b in years:
                if a == b:
                    continue
                f, s = fits[a, name], seasons[b]
                T_mean = s["forcing"].mean(s["forcing"].air_temperature_C, s["t"][0],
                                           s["t"][-1])
                pred = ice_height_m(parse_model(name), s["forcing"], f.values, s["t"],
                                    T_mean_C=T_mean)
                r = s["z"] - pred
                errs.append(float(np.sqrt(np.mean((r - r.mean()) ** 2))))
        print(f"| {name} | " + " | ".join(f"{e * 100:.1f}" for e in errs)
              + f" | {np.mean(errs) * 100:.1f} |")


if __name__ == "__main__":
    main()
