"""The 2D DEM-thermal dirt-cone simulator (pure computation; no file I/O here).

- :mod:`.kernels`: numba kernels (contacts, dimers, velocity Verlet, Verlet lists);
- :mod:`.engine`: :class:`GrainSystem`, the contact law and the stability guards;
- :mod:`.piles`: initial assemblies (dimer piles, the ice layer, the LAMMPS lattice);
- :mod:`.heat`: the steady heat solve in the granular layer (P1 FEM, mapped mesh);
- :mod:`.profiles`: ice and grain-top profiles and the cone diagnostics;
- :mod:`.simulation`: the coupled run, presets and parameters.
"""
