"""The measurement protocols of docs/simulator.md on small systems (a few seconds each):
a thin layer's stopping angle on the ice row, and a cut pile that holds or avalanches."""

from __future__ import annotations

import dataclasses
import functools

import pytest

from dirtcone.model.dem.protocols import (
    downslope_creep_over_r,
    layer_on_ice,
    settled_pile_side_angles_deg,
)
from dirtcone.model.dem.simulation import demo_preset


@pytest.mark.parametrize("theta_deg, flows", [(20.0, False), (36.0, True)])
def test_thin_layer_on_the_ice_row_holds_at_20_deg_and_flows_at_36(theta_deg, flows):
    """mu = 0.6, a 4 <r> layer (measured: creep 0.00 <r> at 20 deg, 13.7 <r> at 36)."""
    cfg = demo_preset(0.6)
    layer = layer_on_ice(cfg, 4.0)
    creep = downslope_creep_over_r(layer, cfg, theta_deg)
    assert (creep > 1.0) == flows
    if not flows:
        assert abs(creep) < 0.05


@functools.cache
def _side_angle_deg(mu: float, cut_deg: float) -> float:
    """The settled side angle of a 20 <r> pile cut at ``cut_deg``, seed 2 (computed once
    per module: the tests below share the mu = 0.6, 35 deg pile)."""
    base = demo_preset(mu)
    base = dataclasses.replace(base, run=dataclasses.replace(base.run, seed=2))
    cfg = dataclasses.replace(base, pile=dataclasses.replace(
        base.pile, build_side_angle_deg=cut_deg, domain_width_over_R0=3.0))
    left, right = settled_pile_side_angles_deg(cfg)[(0.2, 0.8)]
    return 0.5 * (left + right)


def test_a_pile_holds_a_35_deg_cut_and_avalanches_from_60():
    """20 <r>, mu = 0.6, seed 2 (measured: 33.5 deg held from the 35 deg cut; the 60 deg
    cut runs out at 24.2 deg)."""
    angles = {cut: _side_angle_deg(0.6, cut) for cut in (35.0, 60.0)}
    assert angles[35.0] == pytest.approx(33.5, abs=2.0)
    assert angles[60.0] < angles[35.0] - 5.0


def test_a_cut_pile_holds_a_steeper_side_with_more_friction():
    """20 <r> piles cut at 35 deg, seed 2 (measured: 28.1 deg held at mu = 0.3, 33.5 at
    mu = 0.6): the side angle a pile holds grows with friction. The 40 <r> piles of the
    paper's friction study: benchmarks/bench_dem_repose.py --mu 0.3 0.6."""
    angles = {mu: _side_angle_deg(mu, 35.0) for mu in (0.3, 0.6)}
    assert angles[0.3] == pytest.approx(28.1, abs=2.0)
    assert angles[0.6] > angles[0.3] + 3.0
