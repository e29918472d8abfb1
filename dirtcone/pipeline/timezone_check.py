"""Is the declared time zone plausible? The sun says when local noon is.

With the site's longitude, solar noon in UTC is known for every day (the equation of
time included). A station's mean diurnal shortwave cycle, and a camera's mean diurnal
brightness, peak near solar noon; a logger or camera clock whose declared zone is wrong
by N hours shifts that peak by N hours. A peak more than :data:`MAX_OFFSET_H` from solar
noon gets a warning that names the zone that would put it there.

The peak is the circular mean of the hour of day weighted by the mean value at that hour
(for a cycle symmetric about noon, its centre); cloud or shade in the morning or the
afternoon move it by well under an hour on a multi-day series.
"""

from __future__ import annotations

import datetime as dt
import math
import zoneinfo

import numpy as np

#: a diurnal peak further than this from solar noon is reported [h]
MAX_OFFSET_H = 1.5


def equation_of_time_min(day_of_year) -> np.ndarray:
    """Apparent minus mean solar time [min] (Spencer 1971's Fourier series; +-0.5 min)."""
    g = 2 * np.pi * (np.asarray(day_of_year, float) - 1) / 365.0
    return 229.18 * (0.000075 + 0.001868 * np.cos(g) - 0.032077 * np.sin(g)
                     - 0.014615 * np.cos(2 * g) - 0.040849 * np.sin(2 * g))


def solar_noon_utc_h(times, longitude_deg: float) -> float:
    """Mean solar noon [h UTC] over the days of ``times`` (datetime64) at a longitude
    [deg, east positive]: 12 - lon/15 - EoT/60."""
    days = np.unique(np.asarray(times).astype("datetime64[D]"))
    doy = (days - days.astype("datetime64[Y]")).astype(int) + 1
    return float(np.mean(12.0 - longitude_deg / 15.0 - equation_of_time_min(doy) / 60.0))


def diurnal_peak_utc_h(times, values) -> float | None:
    """The hour [h UTC] at the centre of the mean diurnal cycle of ``values`` (>= 0 where
    the sun is up), or None when there is not at least one full day of positive values."""
    t = np.asarray(times).astype("datetime64[s]")
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if t.size < 8 or (t[-1] - t[0]) < np.timedelta64(1, "D"):
        return None
    hours = ((t - t.astype("datetime64[D]")).astype(float) / 3600.0)
    bins = np.floor(hours * 2).astype(int) % 48        # half-hour bins
    means = np.array([v[bins == b].mean() if (bins == b).any() else np.nan
                      for b in range(48)])
    means = np.clip(np.nan_to_num(means - np.nanmin(means)), 0, None)
    if means.sum() <= 0:
        return None
    angle = 2 * np.pi * (np.arange(48) + 0.5) / 48
    mean_angle = math.atan2((means * np.sin(angle)).sum(), (means * np.cos(angle)).sum())
    return (mean_angle * 24 / (2 * np.pi)) % 24


def zone_name(offset_h: int) -> str:
    """The fixed-offset IANA zone of a UTC offset [h]: 0 -> 'UTC', +1 -> 'Etc/GMT-1'."""
    if offset_h == 0:
        return "UTC"
    return f"Etc/GMT{'-' if offset_h > 0 else '+'}{abs(offset_h)}"


def _utc_offset_h(zone: str, when) -> float:
    t = dt.datetime.fromisoformat(str(np.datetime64(when, "s")))
    off = zoneinfo.ZoneInfo(zone).utcoffset(t)
    return 0.0 if off is None else off.total_seconds() / 3600.0


def timezone_warning(times, values, *, longitude_deg: float, declared_zone: str,
                     what: str, key: str) -> str | None:
    """A warning when the diurnal peak of ``values`` at ``times`` (UTC, converted with
    ``declared_zone``) lies more than :data:`MAX_OFFSET_H` from solar noon, else None.

    ``what`` names the series ("the station's shortwave"), ``key`` the setting to change
    ("[weather] timezone").
    """
    peak = diurnal_peak_utc_h(times, values)
    if peak is None:
        return None
    noon = solar_noon_utc_h(times, longitude_deg)
    offset = (peak - noon + 12) % 24 - 12
    if abs(offset) <= MAX_OFFSET_H:
        return None
    declared = _utc_offset_h(declared_zone, np.asarray(times)[len(times) // 2])
    fits = zone_name(round(declared + offset))

    def hm(h):
        h = h % 24
        return f"{int(h):02d}:{round(60 * (h % 1)) % 60:02d}"

    return (f"{what} peaks at {hm(peak)} UTC on average, {abs(offset):.1f} h "
            f"{'after' if offset > 0 else 'before'} solar noon at longitude "
            f"{longitude_deg:g} deg ({hm(noon)} UTC): {key} = {declared_zone!r} looks wrong; "
            f"the zone that puts the peak at noon is {fits!r} (check the logger's clock "
            f"setting before changing it)")


def station_timezone_warning(ds, wsite) -> str | None:
    """The check for a checked station series ``ds`` of a weather site (None without
    ``[site] longitude_deg`` or shortwave)."""
    name = "surface_downwelling_shortwave_flux_in_air"
    lon = wsite.site.longitude_deg
    if lon is None or name not in ds:
        return None
    lon = lon - 360.0 if lon > 180 else lon
    return timezone_warning(ds["time"].values, ds[name].values, longitude_deg=lon,
                            declared_zone=wsite.weather.timezone,
                            what="the station's shortwave", key="[weather] timezone")


def frame_brightness(frames, *, max_frames: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """UTC times (datetime64) and mean grey values of up to ``max_frames`` frames spread
    over the sequence (``frames``: :class:`dirtcone.timelapse.frames.Frame` objects), read
    at 1/8 size (JPEG draft mode); unreadable or truncated files are left out."""
    from PIL import Image

    frames = list(frames)
    if len(frames) > max_frames:
        idx = np.linspace(0, len(frames) - 1, max_frames).round().astype(int)
        frames = [frames[i] for i in idx]
    times, grey = [], []
    for f in frames:
        try:
            with Image.open(f.path) as im:
                im.draft("L", (max(1, im.width // 8), max(1, im.height // 8)))
                mean = float(np.asarray(im.convert("L"), dtype=float).mean())
        except (OSError, ValueError):          # unreadable or truncated: left out
            continue
        times.append(np.datetime64(f.time.astimezone(dt.UTC).replace(tzinfo=None), "s"))
        grey.append(mean)
    return np.asarray(times, dtype="datetime64[s]"), np.asarray(grey)


def camera_timezone_warning(frames, *, longitude_deg: float | None,
                            declared_zone: str) -> str | None:
    """The check for a camera's frames (None without a longitude)."""
    if longitude_deg is None:
        return None
    times, grey = frame_brightness(frames)
    if times.size < 8:
        return None
    lon = longitude_deg - 360.0 if longitude_deg > 180 else longitude_deg
    return timezone_warning(times, grey, longitude_deg=lon, declared_zone=declared_zone,
                            what="the frames' brightness", key="[camera] timezone")
