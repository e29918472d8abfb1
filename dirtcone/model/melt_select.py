"""Choosing a melt model: ``auto``'s one-standard-error rule over cross-validated fits."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model.melt import AUTO_CANDIDATES, MeltForcing, measured_albedo, parse_model
from dirtcone.model.melt_fit import MeltFit, albedo_check, fit_melt


@dataclass(frozen=True)
class MeltSelection:
    """Result of :func:`select_melt_model`: the chosen fit, all candidates, and why."""

    chosen: MeltFit
    candidates: tuple[MeltFit, ...]
    reason: str


def select_melt_model(forcing: MeltForcing, t_obs_s, z_obs_m, cv_groups, *,
                      candidates: Sequence[str] = AUTO_CANDIDATES, bootstrap: int = 200,
                      seed: int = 0, posterior: str = "never", **kwargs) -> MeltSelection:
    """``auto``: the simplest model whose cross-validated RMSE is within one standard error
    of the best (the one-standard-error rule): no more model than the data support.

    Candidates whose forcing is missing (no wind, no upwelling shortwave for the
    ``+measured-albedo`` ones) are skipped; candidates whose parameters cannot be separated
    (or that could not be cross-validated), and then those with a parameter at a physical
    bound, are excluded before the rule, and the reason says so (when every candidate is
    at a bound the reason carries a WARNING); "simplest" orders by the number of
    parameters, then constant-T < time-T < wind.
    """
    fits = []
    skipped = []
    no_up = []
    no_seb = []
    for name in candidates:
        model = parse_model(name)
        if model.wind and forcing.wind_speed_m_s is None:
            skipped.append(name)
            continue
        if model.measured_albedo and forcing.upwelling_shortwave_W_m2 is None:
            no_up.append(name)
            continue
        if model.energy_balance and forcing.turbulent_W_m2 is None:
            no_seb.append(name)
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DirtconeWarning)
            fits.append(fit_melt(model, forcing, t_obs_s, z_obs_m, cv_groups=cv_groups,
                                 bootstrap=0, uncertainty="covariance", seed=seed, **kwargs))
    scored = [f for f in fits if f.cv_rmse_m is not None]
    if not scored:
        raise ModelDomainError("auto needs leave-one-day-out cross-validation: the "
                               "observations must span at least 3 days")
    unscored = [f.model.name for f in fits if f.cv_rmse_m is None]
    separable = [f for f in scored
                 if not any("cannot be separated" in w for w in f.warnings)]
    inseparable = [f.model.name for f in scored if f not in separable]
    physical = [f for f in separable if f.physical]
    unphysical = [f for f in separable if not f.physical]
    # a fixed measured albedo that the free fit of the same model contradicts (a physical
    # fit, > 3 sigma away) is the albedo of another surface than the cones' ice: out
    contradicted = []
    t_arr = np.asarray(t_obs_s, float)
    free = {f.model.name: f for f in fits if not f.model.measured_albedo}
    for f in list(physical):
        if not f.model.measured_albedo:
            continue
        twin = free.get(f.model.name.replace("+measured-albedo", ""))
        if twin is None or not twin.physical:
            continue
        try:
            albedo, albedo_se, _ = measured_albedo(forcing, t_arr[0], t_arr[-1])
        except ModelDomainError:         # no daytime interval: nothing to compare with
            continue
        if albedo_check(twin, albedo, albedo_se) is not None:
            physical.remove(f)
            a, a_se = twin.param("alpha_ice")
            contradicted.append(f"{f.model.name} (the measured albedo {albedo:.3f} is "
                                f"{abs(a - albedo) / a_se:.1f} sigma from {twin.model.name}'s "
                                f"alpha_ice {a:.3f}: the station's sensor sees another "
                                f"surface)")
    ok = physical or separable or scored
    best = min(ok, key=lambda f: f.cv_rmse_m)
    threshold = best.cv_rmse_m + (best.cv_rmse_se_m or 0.0)
    eligible = sorted((f for f in ok if f.cv_rmse_m <= threshold),
                      key=lambda f: f.model.complexity)
    pick = eligible[0]
    if pick is best:
        reason = (f"{pick.model.name} has the lowest cross-validated RMSE "
                  f"({pick.cv_rmse_m * 1e3:.2f} mm) and no simpler model is within one "
                  f"standard error ({best.cv_rmse_se_m * 1e3:.2f} mm) of it")
    else:
        reason = (f"{pick.model.name} is the simplest model whose cross-validated RMSE "
                  f"({pick.cv_rmse_m * 1e3:.2f} mm) is within one standard error of the best "
                  f"({best.model.name}: {best.cv_rmse_m * 1e3:.2f} +- "
                  f"{best.cv_rmse_se_m * 1e3:.2f} mm): the data do not support the extra "
                  f"complexity")
    if inseparable and separable:
        reason += (f"; excluded {', '.join(inseparable)} (parameters cannot be separated by "
                   f"these data)")
    if not separable:
        reason += "; no candidate's parameters can be separated by these data: treat the " \
                  "choice with caution"
    if contradicted and physical:
        reason += "; excluded " + ", ".join(contradicted)
    if unphysical and physical:
        reason += "; excluded " + ", ".join(
            f"{f.model.name} ({', '.join(f.at_bound)} at a physical bound)" for f in unphysical)
    if separable and not physical:
        reason += ("; WARNING: every candidate has a parameter at a physical bound ("
                   + "; ".join(f"{f.model.name}: {', '.join(f.at_bound)}" for f in unphysical)
                   + f"), so {pick.model.name} is not a physical fit: the forcing or the "
                   f"observations are probably biased (check the station's correction to the "
                   f"site and the sign of z_ice)")
    if unscored:
        reason += f"; excluded {', '.join(unscored)} (too few days to cross-validate)"
    if skipped:
        reason += f"; skipped {', '.join(skipped)} (no wind speed in the forcing)"
    if no_seb:
        reason += (f"; skipped {', '.join(no_seb)} (the energy balance needs the measured "
                   f"longwave in and out, humidity, pressure and wind)")
    if no_up:
        reason += (f"; skipped {', '.join(no_up)} (no upwelling shortwave: no measured "
                   f"albedo)")
    chosen = fit_melt(pick.model, forcing, t_obs_s, z_obs_m, cv_groups=cv_groups,
                      bootstrap=bootstrap, seed=seed, posterior=posterior, **kwargs)
    cands = tuple(chosen if f.model == pick.model else f for f in fits)
    return MeltSelection(chosen=chosen, candidates=cands, reason=reason)
