"""The camera-clock and station-clock checks against the sun: no check without a daily
cycle, and a suggested zone only where one is plausible and exists."""

from __future__ import annotations

import datetime as dt
import types
import zoneinfo

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dirtcone.pipeline.timezone_check import (
    MAX_ZONE_FROM_SOLAR_H,
    camera_clock_check,
    distinct_hours,
    suggested_zone,
    timezone_warning,
)

#: Columbia Glacier, Alaska (the AK10 camera)
COLUMBIA_LON = -147.1


def _frames(tmp_path, times_utc, grey):
    """Tiny grey JPEGs, one per time, as the frame objects the check reads."""
    from PIL import Image

    frames = []
    for i, (t, g) in enumerate(zip(times_utc, grey, strict=True)):
        path = tmp_path / f"f{i:04d}.jpg"
        Image.new("L", (64, 48), round(g)).save(path)
        frames.append(types.SimpleNamespace(path=path, time=t))
    return frames


def _brightness(t_utc, noon_utc_h):
    """Grey of a sunny day: bright around noon, dark at night [0-255]."""
    h = t_utc.hour + t_utc.minute / 60
    return 20 + 200 * max(0.0, np.cos((h - noon_utc_h) / 24 * 2 * np.pi) - 0.2)


def test_distinct_hours():
    t = np.array(["2009-08-03T05:54", "2009-08-04T05:14", "2009-08-05T06:01"],
                 dtype="datetime64[m]")
    assert distinct_hours(t) == 2


def test_daily_frames_are_not_checked_and_no_zone_is_suggested(tmp_path):
    # one frame a day at 05:14-05:54 UTC (the Columbia camera), 30 days
    start = dt.datetime(2009, 8, 3, 5, 14, tzinfo=dt.UTC)
    times = [start + dt.timedelta(days=d, minutes=40 * (d % 2)) for d in range(30)]
    frames = _frames(tmp_path, times, [100 + 30 * (d % 3) for d in range(30)])
    check = camera_clock_check(frames, longitude_deg=COLUMBIA_LON, declared_zone="UTC")
    assert check.warning is None
    assert "not enough frames per day to check the camera clock" in check.note
    assert "1 distinct hour " in check.note and "Etc/" not in check.note
    # the series check itself finds no peak there either
    t64 = np.array([np.datetime64(t.replace(tzinfo=None), "s") for t in times])
    assert timezone_warning(t64, np.ones(t64.size), longitude_deg=COLUMBIA_LON,
                            declared_zone="UTC", what="x", key="k") is None


def test_a_clock_on_alaska_time_declared_utc_suggests_utc_minus_8(tmp_path):
    """Frames stamped in AKDT (UTC-8) but declared UTC: the stamps read 8 h early, so the
    peak is 8 h before solar noon, and the zone suggested is UTC-8, 'Etc/GMT+8' (POSIX's
    inverted sign), not 'Etc/GMT-8' (UTC+8)."""
    akdt = zoneinfo.ZoneInfo("America/Anchorage")
    noon_utc = 12 - COLUMBIA_LON / 15                      # 21:48 UTC
    true_utc = [dt.datetime(2009, 8, 3, tzinfo=dt.UTC) + dt.timedelta(hours=h)
                for h in range(0, 24 * 6, 1)]
    stamped = [t.astimezone(akdt).replace(tzinfo=dt.UTC) for t in true_utc]  # read as UTC
    frames = _frames(tmp_path, stamped, [_brightness(t, noon_utc) for t in true_utc])
    check = camera_clock_check(frames, longitude_deg=COLUMBIA_LON, declared_zone="UTC")
    assert check.note is None and check.warning is not None
    assert "'Etc/GMT+8'" in check.warning
    assert zoneinfo.ZoneInfo("Etc/GMT+8").utcoffset(None) == dt.timedelta(hours=-8)
    # and declared in the right zone: quiet
    frames = _frames(tmp_path, [t.astimezone(akdt) for t in true_utc],
                     [_brightness(t, noon_utc) for t in true_utc])
    assert camera_clock_check(frames, longitude_deg=COLUMBIA_LON,
                              declared_zone="America/Anchorage") == type(check)()


def test_a_peak_no_plausible_zone_explains_gets_no_zone():
    """A zone 11 h east declared at 170 E with the peak 8 h late: 'Etc/GMT-19' before (a
    zone that does not exist); no zone within 3 h of UTC+11.3 explains it."""
    assert suggested_zone(11.0, 8.0, 170.0) is None
    t = np.arange("2019-06-07", "2019-06-12", np.timedelta64(1, "h"), dtype="datetime64[h]")
    h = (t - t.astype("datetime64[D]")).astype(float)
    noon = 12 - 170.0 / 15
    sw = np.clip(np.cos((h - noon - 5) / 24 * 2 * np.pi) - 0.2, 0, None) * 900
    w = timezone_warning(t, sw, longitude_deg=170.0, declared_zone="UTC", what="x",
                         key="[camera] timezone")
    assert w is not None and "Etc/" not in w and "no time zone within 3 h" in w


@given(lon=st.floats(-180, 180), declared=st.integers(-12, 14),
       offset=st.floats(-12, 12, exclude_max=True))
def test_every_suggested_zone_exists_and_is_near_the_solar_zone(lon, declared, offset):
    zone = suggested_zone(float(declared), offset, lon)
    if zone is None:
        return
    utc_offset_h = zoneinfo.ZoneInfo(zone).utcoffset(None).total_seconds() / 3600
    assert abs(utc_offset_h - lon / 15) <= MAX_ZONE_FROM_SOLAR_H
    assert (utc_offset_h - round(declared + offset)) % 24 == 0      # the same clock


@pytest.mark.shared
def test_the_columbia_frames_give_no_alarm(shared_dir):
    """The real daily frames (05:14-05:54 UTC, documented as UTC): no warning, a note."""
    from dirtcone.timelapse.frames import discover_frames

    folder = shared_dir / "data" / "timelapse" / "columbia_AK10_2009"
    if not folder.is_dir():
        pytest.skip("Columbia frames not in ../shared")
    frames = discover_frames(folder, timestamp="exif", timezone="UTC").frames
    check = camera_clock_check(frames, longitude_deg=COLUMBIA_LON, declared_zone="UTC")
    assert check.warning is None
    assert "not enough frames per day to check the camera clock" in check.note
