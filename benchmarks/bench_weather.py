"""Benchmark: read and check a year of 10-min station data, fit each melt model, chart
the parameter-uncertainty error against cost for the uncertainty methods, and measure on
realistic synthetic field cases which ingredient biases the fit and how often each
method's intervals cover the truth.

    python benchmarks/bench_weather.py [--quick] [--seeds 100] [--only field]

Prints its figures; writes docs/figures/weather_uncertainty_cost.png,
docs/figures/melt_alpha_heff_ridge.png (and the Eq. 7 melt ratio figure
docs/figures/melt_ratio_vs_thickness.png).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.model.melt_fit import fit_melt
from dirtcone.model.melt_select import select_melt_model
from dirtcone.pipeline.melt_job import field_case_inputs, fit_field_case
from dirtcone.pipeline.plots_melt import plot_melt_ratio
from dirtcone.weather.ablation import Ablation
from dirtcone.weather.correction import site_correct
from dirtcone.weather.forcing import forcing_from_weather
from dirtcone.weather.qc import quality_control
from dirtcone.weather.readers import read_toa5
from dirtcone.weather.site import SiteConfig, WeatherConfig
from dirtcone.weather.synthetic import (
    Ingredients,
    Truth,
    field_case,
    synthetic_ablation,
    synthetic_station,
    truth_forcing,
    write_toa5,
)

FIGURES = Path(__file__).resolve().parents[1] / "docs" / "figures"


def best_of(fn, repeat=3):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def bench_year(tmp: Path) -> None:
    station = synthetic_station(start="2019-01-01 00:10", days=365.0, seed=1)
    path = write_toa5(station.frame, tmp / "year.dat")
    print(f"year of 10-min data: {len(station.frame)} rows, {path.stat().st_size / 1e6:.1f} MB")
    t_read, raw = best_of(lambda: read_toa5(path))
    t_qc, checked = best_of(lambda: quality_control(raw))
    site, weather = SiteConfig(altitude_m=2000.0), WeatherConfig(file=path,
                                                                 station_altitude_m=2600.0)
    t_corr, ds = best_of(lambda: site_correct(checked, site, weather))
    print(f"  read_toa5          {t_read * 1e3:8.1f} ms")
    print(f"  quality_control    {t_qc * 1e3:8.1f} ms")
    print(f"  site_correct       {t_corr * 1e3:8.1f} ms")
    print(f"  read + check total {(t_read + t_qc + t_corr) * 1e3:8.1f} ms")

    forcing_true, origin = truth_forcing(station, station_altitude_m=2600.0,
                                         site_altitude_m=2000.0)
    for label, first, days in (("12-day campaign from 1 June", "2019-06-01", 12),
                               ("92-day season Jun-Aug", "2019-06-01", 92),
                               ("full year", "2019-01-01", 366)):
        bench_period(label, np.datetime64(first), days, ds, forcing_true, origin)


def bench_period(label, first, days, ds, forcing_true, origin) -> None:
    obs_all = synthetic_ablation(forcing_true, origin, Truth(model="wind"), seed=3)
    when = obs_all["time"].to_numpy()
    obs = obs_all[(when >= first) & (when < first + np.timedelta64(days, "D"))]
    times = obs["time"].to_numpy().astype("datetime64[ns]")
    z = -obs["z_ice_m"].to_numpy()          # heights, for the fit
    abl = Ablation(path="bench", times=times, z_ice_m=-z, lines=np.arange(times.size) + 2)
    forcing, f_origin, _ = forcing_from_weather(ds, abl)
    t = (times - f_origin).astype(np.int64) / 1e9
    groups = times.astype("datetime64[D]").astype(np.int64)
    print(f"{label}: {t.size} observations, {forcing.shortwave_W_m2.size} forcing intervals")
    for name in ("constant-T", "time-T", "wind"):
        t_fit, fit = best_of(lambda name=name: fit_melt(name, forcing, t, z,
                                                        uncertainty="covariance"))
        print(f"  {name:10s} fit {t_fit * 1e3:8.1f} ms   rmse {fit.rmse_m * 1e3:6.2f} mm   "
              + ", ".join(f"{n}={v:.3f}+-{s:.3f}" for n, v, s in
                          zip(fit.param_names, fit.values, fit.stderr, strict=True)))
    if days <= 92:
        t_auto, sel = best_of(lambda: select_melt_model(forcing, t, z, groups, bootstrap=200),
                              repeat=1)
        print(f"  auto (3 models x leave-one-day-out CV, 200-refit bootstrap of the "
              f"chosen): {t_auto:.2f} s -> {sel.chosen.model.name}")


def bench_uncertainty(n_seeds: int, sizes: tuple[int, ...]) -> None:
    """Error of the reported standard errors against the true sampling spread."""
    station = synthetic_station(days=12.0, seed=11)
    forcing, origin = truth_forcing(station, station_altitude_m=2600.0, site_altitude_m=2000.0)
    truth = Truth(model="time-T")
    base = synthetic_ablation(forcing, origin, truth, seed=0, noise_m=0.0)
    t = (base["time"] - origin).dt.total_seconds().to_numpy()
    z_true = -base["z_true_m"].to_numpy()   # heights, for the fit
    rho, sigma = 0.7, 0.005

    def noise(rng):
        e = np.empty(t.size)
        e[0] = rng.normal(0, sigma)
        shocks = rng.normal(0, sigma * np.sqrt(1 - rho ** 2), t.size)
        for i in range(1, t.size):
            e[i] = rho * e[i - 1] + shocks[i]
        return e

    rng = np.random.default_rng(99)
    mc = np.array([fit_melt("time-T", forcing, t, z_true + noise(rng),
                            uncertainty="covariance").values for _ in range(400)])
    sd_true = mc.std(axis=0, ddof=1)
    print(f"uncertainty methods (time-T, 12 days, AR(1) errors rho={rho}, sigma={sigma * 1e3} mm;"
          f" true sampling sd from 400 Monte-Carlo fits: alpha {sd_true[0]:.4f}, "
          f"h_eff {sd_true[1]:.3f})")
    methods = ([("covariance", 0)] + [(f"bootstrap B={b}", b) for b in sizes]
               + [("AR(1) likelihood", -1)])
    rows = []
    rng = np.random.default_rng(5)
    draws = [z_true + noise(rng) for _ in range(n_seeds)]
    for label, b in methods:
        ses, covered, d2s = [], np.zeros(2), []
        t0 = time.perf_counter()
        for k, z in enumerate(draws):
            fit = fit_melt("time-T", forcing, t, z, bootstrap=max(b, 0), seed=k,
                           uncertainty="covariance" if b == 0 else
                           "ar1" if b < 0 else "bootstrap")
            ses.append(fit.stderr)
            covered += np.abs(fit.values - truth.params()) < fit.stderr
            d2s.append(fit.joint_deviation(dict(zip(fit.param_names, truth.params(),
                                                    strict=True))).d2)
        cost = (time.perf_counter() - t0) / n_seeds
        ses = np.array(ses)
        rel_err = np.sqrt(np.mean((ses / sd_true - 1.0) ** 2, axis=0))
        rows.append((label, b, cost, rel_err, covered / n_seeds))
        print(f"  {label:18s} {cost * 1e3:8.1f} ms/fit   rms rel. error of stderr: alpha "
              f"{rel_err[0]:.2f}, h_eff {rel_err[1]:.2f}   1-sigma coverage: "
              f"{covered[0] / n_seeds:.2f}, {covered[1] / n_seeds:.2f}   joint (d2 <= 1, "
              f"<= 4): {np.mean(np.array(d2s) <= 1):.2f}, {np.mean(np.array(d2s) <= 4):.2f}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for j, pname in enumerate(("alpha_ice", "h_eff")):
        ax.plot([r[2] * 1e3 for r in rows], [r[3][j] for r in rows], "o-", label=pname)
        for r in rows if j == 0 else ():
            ax.annotate(r[0].replace("bootstrap ", ""), (r[2] * 1e3, r[3][j]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel("cost per fit [ms] (this machine)")
    ax.set_ylabel("rms relative error of the stderr")
    ax.set_title(f"stderr vs true spread, AR(1) errors rho={rho} ({n_seeds} draws)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    FIGURES.mkdir(parents=True, exist_ok=True)
    out = FIGURES / "weather_uncertainty_cost.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")


IDEAL = Ingredients(station_above_m=0.0, logger_gap_minutes=0.0, sensor_noise=False,
                    frame_offset_s=0.0, white_noise_m=0.0, ar1_sigma_m=0.0)
INGREDIENTS = {
    "ideal (none)": IDEAL,
    "station 600 m above the site": dataclasses.replace(IDEAL, station_above_m=600.0),
    "90-min logger gap at midday": dataclasses.replace(IDEAL, logger_gap_minutes=90.0),
    "sensor noise, night SW offsets": dataclasses.replace(IDEAL, sensor_noise=True),
    "frames 5 min off the logger grid": dataclasses.replace(IDEAL, frame_offset_s=300.0),
    "all of them (no tracking error)": Ingredients(white_noise_m=0.0, ar1_sigma_m=0.0),
    "white tracking error 2 mm only": dataclasses.replace(IDEAL, white_noise_m=0.002),
    "AR(1) tracking error only": dataclasses.replace(IDEAL, ar1_sigma_m=0.004),
}


def bench_field_cases(n_seeds: int, n_ingredient_seeds: int = 5, *,
                      ingredients: bool = True) -> None:
    """Which ingredient of a realistic field case biases the fit, and the coverage of
    each uncertainty method over ``n_seeds`` full cases (truth: constant-T, alpha_ice =
    0.32, h_eff = 14.8)."""
    truth = Truth(model="constant-T")
    tv = np.array(truth.params())
    with tempfile.TemporaryDirectory() as tmp:
        print(f"field cases, constant-T truth alpha_ice = {tv[0]}, h_eff = {tv[1]}: recovered "
              f"values per ingredient (mean and sd over {n_ingredient_seeds} seeds)")
        for label, ing in (INGREDIENTS if ingredients else {}).items():
            v = np.array([fit_field_case(field_case(s, truth=truth, ingredients=ing), tmp,
                                         uncertainty="covariance").values
                          for s in range(n_ingredient_seeds)])
            print(f"  {label:34s} alpha {v[:, 0].mean():.4f} +- {v[:, 0].std():.4f}   "
                  f"h_eff {v[:, 1].mean():6.3f} +- {v[:, 1].std():.3f}")
        methods = {"covariance": {"uncertainty": "covariance", "posterior": "never"},
                   "block bootstrap B=100": {"uncertainty": "bootstrap", "bootstrap": 100,
                                             "posterior": "never"},
                   "AR(1)+white likelihood": {"uncertainty": "ar1", "posterior": "never"},
                   "AR(1) + MCMC posterior": {"uncertainty": "ar1", "posterior": "auto"}}
        res = {m: [] for m in methods}
        cost = dict.fromkeys(methods, 0.0)
        chain = 0.0
        for seed in range(n_seeds):
            case = field_case(seed, truth=truth)
            t0 = time.perf_counter()
            inputs = field_case_inputs(case, tmp)
            chain += time.perf_counter() - t0
            for m, kw in methods.items():
                t0 = time.perf_counter()
                f = fit_field_case(case, tmp, seed=seed, inputs=inputs, **kw)
                cost[m] += time.perf_counter() - t0
                res[m].append((f.values, f.stderr, f.correlation[0, 1],
                               f.joint_deviation(dict(zip(f.param_names, tv,
                                                          strict=True))).d2))
    print(f"coverage over {n_seeds} full field cases (station 600 m above, 90-min gap, "
          f"sensor noise and night offsets, frames on the hour 04-20 UTC, AR(1) tracking "
          f"error 4 mm / 3 h + white 2 mm):")
    print(f"  {'method':24s} {'1-sigma a, h':>14s} {'2-sigma a, h':>14s} {'mean se a, h':>16s} "
          f"{'ms/fit':>8s}")
    v = None
    for m in methods:
        v = np.array([r[0] for r in res[m]])
        se = np.array([r[1] for r in res[m]])
        z = np.abs(v - tv) / se
        c1, c2 = (z < 1).mean(axis=0), (z < 2).mean(axis=0)
        d2 = np.array([r[3] for r in res[m]])
        print(f"  {m:24s} {c1[0]:6.2f} {c1[1]:6.2f}   {c2[0]:6.2f} {c2[1]:6.2f}   "
              f"{se[:, 0].mean():.4f} {se[:, 1].mean():6.3f} {cost[m] / n_seeds * 1e3:8.0f}"
              f"   joint (d2 <= 1, <= 4): {(d2 <= 1).mean():.2f}, {(d2 <= 4).mean():.2f} "
              f"(targets 0.39, 0.86)")
    print(f"  (writing, reading, checking and correcting each case's log: "
          f"{chain / n_seeds * 1e3:.0f} ms per case)")
    v = np.array([r[0] for r in res["AR(1)+white likelihood"]])
    se = np.array([r[1] for r in res["AR(1)+white likelihood"]])
    r = np.array([r[2] for r in res["AR(1)+white likelihood"]])
    print(f"  spread of the estimates: alpha sd {v[:, 0].std():.4f}, h_eff sd "
          f"{v[:, 1].std():.3f}, mean {v[:, 0].mean():.4f}, {v[:, 1].mean():.3f}; "
          f"their correlation over the cases {np.corrcoef(v.T)[0, 1]:+.3f}, the fits' own "
          f"mean {r.mean():+.3f}")
    _plot_ridge(v, se, r, tv)


def _plot_ridge(v, se, r, tv) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.plot(v[:, 0], v[:, 1], ".", color="0.4", ms=4, label="AR(1) fits, one per case")
    # one case's 1- and 2-sigma ellipses (its covariance)
    k = 0
    cov = np.array([[se[k, 0] ** 2, r[k] * se[k, 0] * se[k, 1]],
                    [r[k] * se[k, 0] * se[k, 1], se[k, 1] ** 2]])
    vals, vecs = np.linalg.eigh(cov)
    ang = np.linspace(0, 2 * np.pi, 200)
    for n_sig, style in ((1, "C0-"), (2, "C0--")):
        pts = (vecs @ (n_sig * np.sqrt(vals)[:, None] * np.vstack((np.cos(ang),
                                                                   np.sin(ang)))))
        ax.plot(v[k, 0] + pts[0], v[k, 1] + pts[1], style, lw=1,
                label=f"case 0: {n_sig}-sigma" if n_sig == 1 else None)
    ax.plot(*tv, "r*", ms=12, label="truth")
    ax.set_xlabel("alpha_ice")
    ax.set_ylabel("h_eff [W m-2 K-1]")
    ax.set_title(f"the alpha_ice / h_eff ridge ({v.shape[0]} field cases, corr "
                 f"{np.corrcoef(v.T)[0, 1]:+.2f})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    FIGURES.mkdir(parents=True, exist_ok=True)
    out = FIGURES / "melt_alpha_heff_ridge.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="fewer draws and sizes")
    parser.add_argument("--seeds", type=int, default=None,
                        help="field cases for the coverage table (default 100; --quick 20)")
    parser.add_argument("--only", choices=("year", "uncertainty", "field", "coverage"),
                        default=None, help="coverage: the field cases' coverage table only")
    args = parser.parse_args()
    if args.only in (None, "year"):
        with tempfile.TemporaryDirectory() as tmp:
            bench_year(Path(tmp))
    if args.only in (None, "uncertainty"):
        if args.quick:
            bench_uncertainty(10, (20, 50))
        else:
            bench_uncertainty(40, (20, 50, 100, 200))
    if args.only in (None, "field", "coverage"):
        bench_field_cases(args.seeds or (20 if args.quick else 100),
                          ingredients=args.only != "coverage")
    out = plot_melt_ratio(FIGURES / "melt_ratio_vs_thickness.png")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
