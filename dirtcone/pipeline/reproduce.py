"""Reproduce the paper's stated results from its stated parameters: docs/reproduction.md.

Every ``stated_*`` value of ``shared/reference/paper_values.toml`` and the paper's worked
numbers are recomputed with dirtcone's model from the *stated* parameters, and tabulated
beside the paper's value with the relative difference. Where they differ by more than the
stated uncertainty, the reason we found is given. No parameter is tuned to match: where a
diagnostic inversion is shown ("the stated value would need ..."), it is labelled as such.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from dataclasses import dataclass
from pathlib import Path

from dirtcone import __version__
from dirtcone.config import load_toml
from dirtcone.io import atomic_write, sha256_file
from dirtcone.model import geometry as geo
from dirtcone.model.cone import ConeParameters, cone_state
from dirtcone.model.insulation import (
    temperature_factor_as_printed,
    temperature_factor_mm_we_per_day_K,
    vt0_over_vice_solar,
)

DEFAULT_VALUES = Path("..") / "shared" / "reference" / "paper_values.toml"


@dataclass(frozen=True)
class Row:
    quantity: str
    source: str
    paper: float | None
    uncertainty: float | None
    computed: float
    unit: str
    reason: str = ""
    comparison: str = "equal"     #: "equal", or "at_least" for a stated lower bound

    @property
    def rel_diff(self) -> float | None:
        if self.paper in (None, 0):
            return None
        return self.computed / self.paper - 1.0

    @property
    def verdict(self) -> str:
        if self.paper is None:
            return "worked number"
        if self.comparison == "at_least":
            return "agrees" if self.computed >= self.paper else "**differs**"
        if self.uncertainty is not None:
            ok = abs(self.computed - self.paper) <= self.uncertainty
        else:       # a rounded statement: agree to the precision it is given in
            ok = abs(self.rel_diff) <= 0.05
        return "agrees" if ok else "**differs**"


def _fmt(x: float | None, unit: str) -> str:
    if x is None:
        return "-"
    scale = {"L": 1e3, "cm": 1e2, "mm": 1e3}.get(unit, 1.0)
    return f"{x * scale:.4g}"


def reproduction_rows(values: dict) -> list[Row]:
    """Recompute the paper's stated results (see module docstring)."""
    field, lab, sim = values["field"], values["lab"], values["simulation"]
    rows: list[Row] = []
    th0 = math.radians(field["theta0_deg"])
    sig_v0 = {1: 0.001, 2: 0.004, 3: 0.0003}
    # Table I volumes (Eq. 17 with theta0 = 55 deg)
    for cone in field["cones"]:
        V0 = geo.initial_volume_3d(cone["R0_m"], cone["e_t0_m"], th0)
        reason = ""
        if abs(V0 / cone["V0_m3"] - 1) > 0.1:
            r_needed = _solve_R0_for_volume(cone["V0_m3"], cone["e_t0_m"], th0)
            lo = geo.initial_volume_3d(cone["R0_m"], cone["e_t0_m"], math.radians(45))
            hi = geo.initial_volume_3d(cone["R0_m"], cone["e_t0_m"], math.radians(65))
            reason = (f"Eq. (17) with Table I's R0 = {cone['R0_m'] * 100:g} cm, e_t0 = "
                      f"{cone['e_t0_m'] * 100:g} cm gives {V0 * 1e3:.1f} L (theta0 = 45-65 "
                      f"deg: {lo * 1e3:.1f}-{hi * 1e3:.1f} L); {cone['V0_m3'] * 1e3:g} L needs R0 = "
                      f"{r_needed * 100:.1f} cm: the table's V0 and R0 do not quite match "
                      f"(within its wide +-{sig_v0[cone['index']] * 1e3:g} L)")
        rows.append(Row(f"Table I: V0 of cone {cone['index']}", "Table I, Eq. (17)",
                        cone["V0_m3"], sig_v0[cone["index"]], V0, "L", reason))
    # 2021 cone, volume conservation
    c21 = field["cone_2021"]
    V0_21 = geo.initial_volume_3d(c21["R0_m"], c21["e_t0_m"], math.radians(c21["theta0_deg"]))
    rows.append(Row("2021 cone: initial volume V0", "suppl., 2021 cone", c21["stated_V0_m3"],
                    0.003, V0_21, "L", "" if abs(V0_21 - c21["stated_V0_m3"]) <= 0.003 else
                    "see Table I"))
    th21 = math.radians(c21["theta_deg"])
    V_21 = geo.cone_volume_3d(c21["H_m"] - c21["e_t_m"], c21["e_t_m"], th21, c21["A"])
    V_alt = geo.cone_volume_3d(c21["H_m"], c21["e_t_m"], th21, field["A"])
    rows.append(Row("2021 cone: final volume V", "suppl., Eq. (13)", c21["stated_V_m3"], 0.005,
                    V_21, "L",
                    f"Eq. (13) with h = H - e_t = {c21['H_m'] - c21['e_t_m']:.3f} m and the "
                    f"cone's measured A = {c21['A']} gives {V_21 * 1e3:.1f} L; the stated 30 L "
                    f"follows if h = H = {c21['H_m']} m and A = {field['A']} are used instead "
                    f"({V_alt * 1e3:.1f} L), which Eq. (13) does not intend (h is the ice "
                    f"height)"))
    rows.append(Row("2021 cone: decompaction f = V/V0", "suppl., 2021 cone", c21["stated_f"],
                    0.3, V_21 / V0_21, "-",
                    "from the V above; the stated 1.4 is V_alt/V0 = "
                    f"{V_alt / V0_21:.2f}"))
    # Field fixed point and cone 2's final height
    delta_f = field["lambda_gravel_W_mK"] / field["h_eff_W_m2K"]
    rows.append(Row("field thermal length delta = lambda/h_eff", "Sec. IV B", field["delta_m"],
                    0.004, delta_f, "cm"))
    base = dict(geometry="3d", theta0_deg=field["theta0_deg"], theta_deg=field["theta_deg"],
                A=field["A"], delta_m=delta_f, alpha_ice=field["alpha_ice"],
                alpha_dirt=field["alpha_dirt"], phi_tilde=field["phi_tilde_mean"],
                f=field["f"])
    c2 = next(c for c in field["cones"] if c["index"] == 2)
    p2 = ConeParameters(**base, R0_m=c2["R0_m"], e_t0_m=c2["e_t0_m"], V0_m3=c2["V0_m3"])
    s2 = cone_state(p2)
    s2_geom = cone_state(p2.replace(V0_m3=None))
    need_theta = _solve_theta_for_e_inf(field["stated_e_t_inf_m"], base)
    lab45 = delta_f * (1 / math.cos(math.radians(45.0)) - 1) / field["A"]
    lab_form = delta_f * (1 / math.cos(math.radians(field["theta_deg"])) - 1) / field["A"]
    rows.append(Row("field steady thickness e_t,inf (fixed point of Eq. 8)", "Sec. IV B",
                    field["stated_e_t_inf_m"], None, s2.e_t_inf_m, "cm",
                    f"delta (K - 1)/A with the solar K of Eq. (8) and the stated theta = 49 "
                    f"deg, A = 0.6, delta = {delta_f * 100:.2f} cm, <Phi~> = 2.4, albedos "
                    f"0.32/0.20 gives {s2.e_t_inf_m * 100:.2f} cm (without the solar factor: "
                    f"{lab_form * 100:.2f} cm). Diagnostic only, not used: 3.4 cm would need "
                    f"theta = {need_theta:.1f} deg (close to theta0 = 55 deg) with everything "
                    f"else as stated; the lab form delta (1/cos theta - 1)/A with theta = 45 "
                    f"deg gives {lab45 * 100:.2f} cm as well: the paper's inputs to this "
                    f"number cannot be identified from the text"))
    e_pap = field["stated_e_t_inf_m"]
    h_pap = float(geo.h_of_e_t("3d", e_pap, s2_geom.k_volume))
    h_pap19 = float(geo.h_of_e_t("3d", e_pap, s2.k_volume))
    rows.append(Row("cone 2 final height H_inf", "Sec. IV B", field["stated_H_inf_cone2_m"],
                    None, s2.H_inf_m, "cm",
                    f"with Table I's V0 = 19 L; with V0 from Eq. (17) ({s2_geom.V0_m3 * 1e3:.1f}"
                    f" L) H_inf = {s2_geom.H_inf_m * 100:.1f} cm. The stated 57 cm is what the "
                    f"paper's own e_t,inf = 3.4 cm and the Eq. (17) volume give together "
                    f"({(h_pap + e_pap) * 100:.1f} cm); with 3.4 cm and Table I's 19 L it "
                    f"would be {(h_pap19 + e_pap) * 100:.1f} cm: both the steady thickness "
                    f"and the volume differ from what the text states"))
    rows.append(Row("cone 2: z_ice at which H is within 5 % of H_inf", "Sec. IV B", 2.2, None,
                    s2.z95_m, "m", f"with V0 from Eq. (17): {s2_geom.z95_m:.2f} m; follows "
                                   f"the e_t,inf difference above"))
    for cone in field["cones"]:
        p = ConeParameters(**base, R0_m=cone["R0_m"], e_t0_m=cone["e_t0_m"],
                           V0_m3=cone["V0_m3"])
        s = cone_state(p)
        rows.append(Row(f"cone {cone['index']}: end of the linear regime z1 (stated: beyond)",
                        "Sec. IV B, Fig. 5", field["stated_linear_regime_z_ice_max_m"], None,
                        s.z1_m, "m",
                        "the paper states the linear regime holds for z_ice < 0.2 m; the model"
                        f"'s transition lasts to z1 = {s.z1_m:.2f} m, consistent with that"
                        if s.z1_m >= 0.2 else "the model's transition ends before 0.2 m",
                        comparison="at_least"))
        rows.append(Row(f"cone {cone['index']}: initial slope <v_t0/v_ice> (Eq. 7)",
                        "suppl. Fig. S-4", None, None,
                        float(vt0_over_vice_solar(cone["e_t0_m"], delta_f, field["alpha_dirt"],
                                                  field["alpha_ice"], field["phi_tilde_mean"])),
                        "-", "the paper plots, but does not tabulate, these slopes"))
    # Temperature factor
    tf = float(temperature_factor_mm_we_per_day_K(field["h_eff_W_m2K"]))
    tf_printed = float(temperature_factor_as_printed(field["h_eff_W_m2K"]))
    tf_printed_900 = float(temperature_factor_as_printed(field["h_eff_W_m2K"],
                                                         rho_ice_kg_m3=900.0))
    rows.append(Row("temperature factor TF (mm w.e. d-1 K-1)", "suppl., ice melting models",
                    field["stated_TF_mm_we_per_day_K"], 0.2, tf, "-",
                    f"TF = h_eff/L_fus x rho_ice/rho_water = {tf:.2f} (rho_ice = 907 kg m-3, the "
                    f"density the paper's L_fus = 303 MJ m-3 = 334 kJ kg-1 x rho_ice implies): "
                    f"a metre of ice is 0.907 m of water. The supplement's formula has the "
                    f"density ratio inverted (rho_water/rho_ice): {tf_printed:.2f} with 907, "
                    f"{tf_printed_900:.2f} with 900 kg m-3, which matches the stated 4.7"))
    # Lab and simulation
    h_lab = lab["v_ice_m_s"] * values["constants"]["L_fus_J_m3"] / 24.6
    rows.append(Row("lab h_eff = v_ice L_fus/(T_air - T_ice)", "suppl. S-1", 8.7, 0.3, h_lab,
                    "-"))
    rows.append(Row("lab lambda of plastic grains = delta h_eff", "suppl. S-1",
                    lab["lambda_plastic_W_mK"], 0.005, lab["delta_m"] * h_lab, "-"))
    rows.append(Row("lab lambda of gravel = delta h_eff", "suppl. S-1",
                    lab["lambda_gravel_W_mK"], 0.05, lab["delta_gravel_m"] * h_lab, "-"))
    e_lab = lab["delta_m"] * (1 / math.cos(math.radians(lab["theta_model_deg"])) - 1) / lab["A"]
    rows.append(Row(f"lab steady thickness e_t,inf (theta = {lab['theta_model_deg']} deg)",
                    "Sec. IV A, Fig. 6b", None, None, e_lab, "mm",
                    "delta (1/cos theta - 1)/A; drawn as dotted lines, not stated"))
    delta_sim = sim["lambda_eff_W_mK"] / sim["h_eff_W_m2K"]
    for mu, th in sim["theta_model_deg"].items():
        e_sim = delta_sim * (1 / math.cos(math.radians(th)) - 1) / sim["stated_A"]
        rows.append(Row(f"simulation steady thickness e_t,inf (mu = {mu}, theta = {th} deg)",
                        "Sec. IV A, Fig. 7b", None, None, e_sim, "mm",
                        f"delta = lambda_eff/h_eff = {delta_sim * 1e3:.0f} mm"))
    u_mean = (field["h_eff_W_m2K"] - field["refined_h0_W_m2K"]) / field["refined_beta_J_m3K"]
    rows.append(Row("mean wind implied by <h0 + beta u> = 14.8", "suppl., Eq. (S-3)", None,
                    None, u_mean, "m/s", "the paper does not state the mean wind; a station "
                                         "log can check it (dirtcone fit-melt)"))
    return rows


def _solve_R0_for_volume(V0, e0, th0):
    from scipy.optimize import brentq

    lo = e0 / math.tan(th0) * (1 + 1e-9)
    return brentq(lambda r: geo.initial_volume_3d(r, e0, th0) - V0, lo, 10.0)


def _solve_theta_for_e_inf(e_inf, base):
    from scipy.optimize import brentq

    def f(th):
        from dirtcone.model.insulation import cone_factor
        K = cone_factor(th, base["alpha_dirt"], base["alpha_ice"], base["phi_tilde"])
        return base["delta_m"] * (K - 1) / base["A"] - e_inf

    return brentq(f, 1.0, 89.0)


NOTES = """\
## Notes on the equations

- **Eq. (16), the 2D initial area.** The paper prints V_2D,0 = (R0 - e_t0/tan theta0) e_t0.
  The whole trapezoid (base 2 R0, top 2 R0 - 2 e_t0/tan theta0) has the area
  (2 R0 - e_t0/tan theta0) e_t0, and only that area, put into Eq. (9), gives the paper's own
  h1 of Eq. (18). dirtcone uses the whole trapezoid (`geometry.initial_volume_2d`); a test
  checks Eq. (18) against it.
- **Eq. (4), H = Bi/(1+Bi) z_ice,** counts the height gained; dirtcone reports the absolute
  height H = h + e_t, so H = e_t0 at z_ice = 0 and H - e_t0 follows Eq. (4) in the transition.
- **The 2021 cone's V0** is said to be "computed from Eq. (13)" (the cone volume); it is
  Eq. (17) (the initial frustum) that gives 21 L.
- **TF.** The supplement writes TF = h_eff rho_water/(L_fus rho_ice). Melt in water
  equivalent is the ice thickness times rho_ice/rho_water, so the factor is inverted; the
  stated 4.7 follows from the printed form with rho_ice = 900 kg m-3. The correct value is
  3.8 mm w.e. d-1 K-1 (3.9 with pure ice's 917 kg m-3), below the 4.5-6.2 mm w.e. d-1 K-1 the paper quotes from the
  literature as compatible.
"""


def write_reproduction(values_path: str | os.PathLike = DEFAULT_VALUES,
                       out_path: str | os.PathLike = "docs/reproduction.md") -> list[Row]:
    """Recompute and write the reproduction table (Markdown), atomically."""
    values = load_toml(values_path)
    rows = reproduction_rows(values)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Reproducing the paper's stated results",
        "",
        f"Generated by `dirtcone reproduce` (dirtcone {__version__}, {stamp}) from "
        f"`{Path(values_path).name}` (sha256 `{sha256_file(values_path)[:16]}...`). Do not edit "
        "by hand: rerun `dirtcone reproduce --values ../shared/reference/paper_values.toml "
        "--out docs/reproduction.md`.",
        "",
        "Every value in the *computed* column comes from the paper's **stated** parameters "
        "through dirtcone's model; nothing is tuned to match. *Agrees* means within the "
        "stated uncertainty (or within 5 % of a rounded value stated without one).",
        "",
        "| quantity | source | paper | computed | unit | rel. diff | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rd = "-" if r.rel_diff is None else f"{r.rel_diff:+.1%}"
        if r.comparison == "at_least":
            rd = f"≥ {_fmt(r.paper, r.unit)} {r.unit} stated"
        paper = _fmt(r.paper, r.unit)
        if r.uncertainty is not None:
            paper += f" ± {_fmt(r.uncertainty, r.unit)}"
        lines.append(f"| {r.quantity} | {r.source} | {paper} | {_fmt(r.computed, r.unit)} | "
                     f"{r.unit} | {rd} | {r.verdict} |")
    lines += ["", "## Reasons for the differences and notes on each row", ""]
    for r in rows:
        if r.reason:
            lines.append(f"- **{r.quantity}** ({r.verdict}): {r.reason}.")
    lines += ["", NOTES, "",
              "## Not reproduced here",
              "",
              "- The simulation's repose angles (31 and 36 deg), cone angles (19 and 26 deg) and "
              "A = 0.6 are outputs of the DEM-thermal simulator (`dirtcone simulate`, "
              "docs/simulator.md), not of the cone model.",
              "- The fits behind alpha_ice = 0.32 and h_eff = 14.8 need the Requin station's "
              "series, which is not available here; `dirtcone fit-melt` does such fits "
              "(docs/weather.md).", ""]
    with atomic_write(out_path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines))
    return rows
