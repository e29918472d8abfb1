"""The paper's physics as plain functions on SI floats and arrays. Reads no files.

- :mod:`~dirtcone.model.insulation`: 1D insulation, solar correction, thermal length (Eqs. 2, 7, S-1).
- :mod:`~dirtcone.model.geometry`: pile and cone volumes, h1, e_t(h) (appendix, Eqs. 9-19).
- :mod:`~dirtcone.model.cone`: the cone-growth model H(z_ice) (Eqs. 3-5, 8).
- :mod:`~dirtcone.model.fitting`: fits of theta, f and delta, and prediction bands.
- :mod:`~dirtcone.model.melt`: enhanced temperature-index melt models and their fit.
- :mod:`~dirtcone.model.dem`: the 2D DEM-thermal simulator (numba).
"""
