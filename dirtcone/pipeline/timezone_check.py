"""Is the declared time zone plausible? The sun says when local noon is.

With the site's longitude, solar noon in UTC is known for every day (the equation of
time included). A station's mean diurnal shortwave cycle, and a camera's mean diurnal
brightness, peak near solar noon; a logger or camera clock whose declared zone is wrong
by N hours shifts that peak by N hours. A peak more than :data:`MAX_OFFSET_H` from solar
noon gets a warning that names the zone that would put it there, when one is plausible:
a zone within :data:`MAX_ZONE_FROM_SOLAR_H` of the site's solar time (longitude / 15 h)
that exists (``Etc/GMT+12`` to ``Etc/GMT-14``; the Etc signs are POSIX's, inverted:
``Etc/GMT+8`` is UTC-8). A series at fewer than :data:`MIN_DISTINCT_HOURS` hours of the
day (one frame a day, at the same time) has no daily cycle to centre: it is not checked,
and the camera's check says so.

The peak is the circular mean of the hour of day weighted by the mean value at that hour
(for a cycle symmetric about noon, its centre); cloud or shade in the morning or the
afternoon move it by well under an hour on a multi-day series.
"""

from __future__ import annotations

import datetime as dt
import math
import zoneinfo
from dataclasses import dataclass

import numpy as np

#: a diurnal peak further than this from solar noon is reported [h]
MAX_OFFSET_H = 1.5
#: a zone suggested is at most this far from the site's solar time, longitude / 15 [h]
#: (civil zones keep within about 3 h of it: western China, Spain, Alaska)
MAX_ZONE_FROM_SOLAR_H = 3.0
#: the fewest distinct hours of the day (UTC) a series needs for its daily cycle's peak
MIN_DISTINCT_HOURS = 6
#: the UTC offsets [h] of the zones that exist: Etc/GMT+12 (UTC-12) to Etc/GMT-14 (UTC+14)
ZONE_OFFSETS_H = range(-12, 15)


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


def distinct_hours(times) -> int:
    """How many distinct hours of the day (UTC, 0-23) the ``times`` (datetime64) fall in."""
    t = np.asarray(times).astype("datetime64[h]")
    return int(np.unique((t - t.astype("datetime64[D]")).astype(int)).size)


def diurnal_peak_utc_h(times, values) -> float | None:
    """The hour [h UTC] at the centre of the mean diurnal cycle of ``values`` (>= 0 where
    the sun is up), or None when there is not at least one full day of positive values
    at :data:`MIN_DISTINCT_HOURS` hours of the day or more."""
    t = np.asarray(times).astype("datetime64[s]")
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    t, v = t[ok], v[ok]
    if t.size < 8 or (t[-1] - t[0]) < np.timedelta64(1, "D"):
        return None
    if distinct_hours(t) < MIN_DISTINCT_HOURS:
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


def solar_zone_h(longitude_deg: float) -> float:
    """The site's solar time's offset from UTC, longitude / 15 [h] (east positive)."""
    return longitude_deg / 15.0


def suggested_zone(declared_offset_h: float, offset_h: float,
                   longitude_deg: float) -> str | None:
    """The fixed-offset zone whose clock puts the peak at noon: the declared zone's UTC
    offset plus the peak's offset from solar noon (a clock ``offset_h`` ahead of what the
    declared zone says runs at UTC + declared + offset), rounded to the hour and wrapped by
    24 h into the zones that exist; None where that zone is further than
    :data:`MAX_ZONE_FROM_SOLAR_H` from the site's solar time (no plausible zone explains
    the peak: a clock set wrongly, or a wrong longitude)."""
    solar = solar_zone_h(longitude_deg)
    for candidate in sorted({round(declared_offset_h + offset_h) + k for k in (-24, 0, 24)},
                            key=lambda h: abs(h - solar)):
        if candidate in ZONE_OFFSETS_H and abs(candidate - solar) <= MAX_ZONE_FROM_SOLAR_H:
            name = zone_name(candidate)
            zoneinfo.ZoneInfo(name)                     # (exists: ZONE_OFFSETS_H)
            return name
    return None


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
    fits = suggested_zone(declared, offset, longitude_deg)

    def hm(h):
        h = h % 24
        return f"{int(h):02d}:{round(60 * (h % 1)) % 60:02d}"

    solar = solar_zone_h(longitude_deg)
    advice = (f"the zone that puts the peak at noon is {fits!r} (check the logger's clock "
              f"setting before changing it)" if fits is not None else
              f"no time zone within {MAX_ZONE_FROM_SOLAR_H:g} h of the site's solar time "
              f"(UTC{solar:+.1f} h) puts the peak at noon: check the clock itself and "
              f"[site] longitude_deg")
    return (f"{what} peaks at {hm(peak)} UTC on average, {abs(offset):.1f} h "
            f"{'after' if offset > 0 else 'before'} solar noon at longitude "
            f"{longitude_deg:g} deg ({hm(noon)} UTC): {key} = {declared_zone!r} looks wrong; "
            f"{advice}")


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


@dataclass(frozen=True)
class ClockCheck:
    """What the camera-clock check found: a ``warning`` (the clock looks wrong) or a
    ``note`` (it could not be checked, and why); both None when it was checked and fits."""

    warning: str | None = None
    note: str | None = None


def camera_clock_check(frames, *, longitude_deg: float | None,
                       declared_zone: str) -> ClockCheck:
    """The camera's clock against the sun (nothing without a longitude). Frames at fewer
    than :data:`MIN_DISTINCT_HOURS` hours of the day (daily frames) are not checked: a
    note says so, and no zone is suggested."""
    if longitude_deg is None:
        return ClockCheck()
    times, grey = frame_brightness(frames)
    if times.size == 0:
        return ClockCheck()
    hours = distinct_hours(times)
    if hours < MIN_DISTINCT_HOURS:
        return ClockCheck(note=(
            f"clock not checked: not enough frames per day to check the camera "
            f"clock (the frames are at {hours} distinct hour{'s' if hours != 1 else ''} of "
            f"the day; the daily cycle of brightness needs {MIN_DISTINCT_HOURS} or more)"))
    if times.size < 8:
        return ClockCheck()
    lon = longitude_deg - 360.0 if longitude_deg > 180 else longitude_deg
    return ClockCheck(warning=timezone_warning(
        times, grey, longitude_deg=lon, declared_zone=declared_zone,
        what="the frames' brightness", key="[camera] timezone"))


def camera_timezone_warning(frames, *, longitude_deg: float | None,
                            declared_zone: str) -> str | None:
    """The warning of :func:`camera_clock_check` (None without one)."""
    return camera_clock_check(frames, longitude_deg=longitude_deg,
                              declared_zone=declared_zone).warning
