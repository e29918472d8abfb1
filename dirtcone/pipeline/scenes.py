"""Field-like synthetic scenes whose piles follow the cone model: the wiring of
:func:`dirtcone.model.outline.pile_outline` (model) into the renderer's scene builders
(:mod:`dirtcone.timelapse.scenes`, which know nothing of the model). Used by
``dirtcone synth-scene --field``, the tests and the benchmarks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dirtcone.model.cone import ConeParameters
from dirtcone.model.outline import PileOutline, pile_outline
from dirtcone.timelapse.scenes import field_spec, outline_scene, pinhole_scene

#: Table I's cone 2 (R0 0.26 m, e_t0 0.10 m, a flat top) under the field model with
#: the sample site's shared parameters: the pile of the field scenes.
FIELD_PILE = dict(geometry="3d", e_t0_m=0.10, theta_deg=49.0, A=0.6, delta_m=0.73 / 14.8,
                  R0_m=0.26, theta0_deg=55.0, V0_m3=0.019, alpha_ice=0.32, alpha_dirt=0.20,
                  phi_tilde=1.2, f=1.4)


def field_outline(n_frames: int, model_lowering_m: float = 0.45,
                  first_lowering_m: float = 0.0) -> PileOutline:
    """:data:`FIELD_PILE`'s outline at bare-ice lowerings evenly from
    ``first_lowering_m`` to ``model_lowering_m`` over ``n_frames`` frames [m]."""
    return pile_outline(ConeParameters(**FIELD_PILE),
                        np.linspace(first_lowering_m, model_lowering_m, n_frames))


def field_scene(out_dir, *, n_frames: int = 34, size: tuple[int, int] = (640, 480),
                seed: int = 5, px_per_m: float = 1 / 0.0031, model_lowering_m: float = 0.45,
                ice_lowering_m: float = 0.10, field=None, command: str | None = None,
                progress=None, **spec_options) -> Path:
    """Render a field-like scene of one pile (:data:`FIELD_PILE`) at ``px_per_m`` (3.1
    mm/px by default): hourly frames from 06:00 to 22:00, the pile's outline from the
    cone model (:func:`dirtcone.model.outline.pile_outline`) at bare-ice lowerings from
    0 to ``model_lowering_m`` over the frames (the whole trapezoid-to-cone transition),
    the ice drawn lowering by ``ice_lowering_m`` (less, so that a short scene keeps the
    pile in view). ``field``: the :class:`~dirtcone.timelapse.synthetic.FieldOptions`
    (default: every realistic switch on, no defect, one cone; one pile per ``cone_x``,
    all alike). Returns the site file's path."""
    spec = field_spec(n_frames=n_frames, size=size, seed=seed, px_per_m=px_per_m,
                      field=field, **spec_options)
    outline = field_outline(n_frames, model_lowering_m)
    return outline_scene(out_dir, spec, H_m=outline.H_m,
                         base_half_width_m=outline.base_half_width_m,
                         top_half_width_m=outline.top_half_width_m,
                         ice_lowering_m=ice_lowering_m, command=command, progress=progress)


def pinhole_field_scene(out_dir, *, n_frames: int = 20, first_lowering_m: float = 0.0,
                        model_lowering_m: float = 0.45, **options) -> dict[str, Path]:
    """:data:`FIELD_PILE` through a tilted pinhole camera
    (:func:`dirtcone.timelapse.scenes.pinhole_scene`, its ``options``), one site file
    per scale method. Returns {method: site file}."""
    outline = field_outline(n_frames, model_lowering_m, first_lowering_m)
    return pinhole_scene(out_dir, H_m=outline.H_m,
                         base_half_width_m=outline.base_half_width_m,
                         top_half_width_m=outline.top_half_width_m, n_frames=n_frames,
                         **options)
