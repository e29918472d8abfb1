"""Weather-station logs -> quality-controlled, site-corrected CF series (xarray)."""
