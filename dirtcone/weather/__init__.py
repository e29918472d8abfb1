"""Weather-station logs -> quality-controlled, site-corrected CF series (xarray).

- :mod:`~dirtcone.weather.vocabulary`: CF standard names, canonical units, unit conversion.
- :mod:`~dirtcone.weather.readers`: Campbell TOA5, CSV with a column map, CF-netCDF.
- :mod:`~dirtcone.weather.qc`: quality flags (CF ancillary variables) and their summary.
- :mod:`~dirtcone.weather.correction`: lapse rate and factors to the site, daily means.
- :mod:`~dirtcone.weather.site`: the site file's ``[site]`` and ``[weather]`` tables.
- :mod:`~dirtcone.weather.station`: the ``dirtcone weather`` job (read, check, correct, write).
- :mod:`~dirtcone.weather.synthetic`: synthetic station logs and ablation with a known truth.
"""
