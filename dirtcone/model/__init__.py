"""The paper's physics as plain functions on SI floats and arrays. Reads no files.

- :mod:`~dirtcone.model.insulation`: 1D insulation, solar correction, thermal length (Eqs. 2, 7, S-1).
- :mod:`~dirtcone.model.geometry`: pile and cone volumes, h1, e_t(h) (appendix, Eqs. 9-19).
- :mod:`~dirtcone.model.cone`: the cone-growth model H(z_ice) (Eqs. 3-5, 8).
- :mod:`~dirtcone.model.fitting`: fits of theta, f and delta, and prediction bands.
- :mod:`~dirtcone.model.melt`: enhanced temperature-index melt models (the physics).
- :mod:`~dirtcone.model.melt_fit`, :mod:`~dirtcone.model.melt_select`: their fit to an
  observed z_ice(t), and ``auto``'s choice among them (:mod:`~dirtcone.model._regression`:
  the statistics they share).
- :mod:`~dirtcone.model.analysis`: one cone's analysis (fit, curve, propagation, band).
- :mod:`~dirtcone.model.pile_heat`: the 2D/1D heat check of a pile (why 1D conduction).
- :mod:`~dirtcone.model.dem`: the 2D DEM-thermal simulator (numba).
- :mod:`~dirtcone.model.transport`: the competing debris-transport theory (Strickland &
  Covington 2024), axisymmetric (numba) and raster.
- :mod:`~dirtcone.model.theories`: one result type for both theories, and the transport
  model's fit; :mod:`~dirtcone.model.theory_tests`: the tests T1-T4 that tell them apart.
"""
