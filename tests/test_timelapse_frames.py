"""Frame discovery (times, order, duplicates, gaps) and the frame quality checks."""

from __future__ import annotations

import datetime as dt

import cv2
import numpy as np
import pytest
from PIL import Image

from dirtcone.errors import InputDataError
from dirtcone.timelapse.frames import (
    FrameUnusable,
    check_quality,
    discover_frames,
    frame_stats,
    read_gray,
)
from dirtcone.timelapse.synthetic import SceneRenderer, SceneSpec


def _textured(seed=0, shape=(240, 320)):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.5)
    return np.clip(60 + (img - img.mean()) * 4 + 60, 0, 255).astype(np.uint8)


def _save(path, img, exif_time=None):
    pil = Image.fromarray(img)
    exif = Image.Exif()
    if exif_time:
        exif.get_ifd(0x8769)[36867] = exif_time
    pil.save(path, exif=exif.tobytes()) if path.suffix == ".jpg" else pil.save(path)


def test_file_name_times_sorted_with_duplicates_and_gaps(tmp_path):
    img = _textured()
    for name in ("IMG_20190607_070000.png", "IMG_20190607_050000.png",
                 "IMG_20190607_060000.tif", "IMG_20190607_110000.jpg"):
        _save(tmp_path / name, img)
    _save(tmp_path / "IMG_20190607_060000.png", img)  # same time as the .tif
    (tmp_path / "notes.txt").write_text("not a frame")
    frames = discover_frames(tmp_path, timestamp="IMG_%Y%m%d_%H%M%S",
                             timezone="Europe/Paris")
    names = [f.name for f in frames.frames]
    assert names == ["IMG_20190607_050000.png", "IMG_20190607_060000.png",
                     "IMG_20190607_070000.png", "IMG_20190607_110000.jpg"]
    assert frames.frames[0].time == dt.datetime(2019, 6, 7, 3, 0, tzinfo=dt.UTC)  # CEST
    assert frames.duplicates == (("IMG_20190607_060000.png", "IMG_20190607_060000.tif"),)
    assert frames.gaps == (("IMG_20190607_070000.png", "IMG_20190607_110000.jpg", 4 * 3600.0),)
    assert any("gap of 4.00 h" in line for line in frames.report())


def test_exif_times_in_the_configured_zone(tmp_path):
    img = _textured()
    _save(tmp_path / "b.jpg", img, "2019:06:07 06:00:00")
    _save(tmp_path / "a.jpg", img, "2019:06:07 07:30:00")
    frames = discover_frames(tmp_path, timestamp="exif", timezone="Europe/Paris")
    assert [f.name for f in frames.frames] == ["b.jpg", "a.jpg"]
    assert frames.frames[1].time == dt.datetime(2019, 6, 7, 5, 30, tzinfo=dt.UTC)
    _save(tmp_path / "c.jpg", img)  # no EXIF time: skipped with the reason
    frames = discover_frames(tmp_path, timestamp="exif", timezone="Europe/Paris")
    assert [f.name for f in frames.frames] == ["b.jpg", "a.jpg"]
    assert [(p.name, why.split(":")[0]) for p, why in frames.unusable] == [
        ("c.jpg", "no_timestamp")]
    assert "c.jpg: no EXIF DateTimeOriginal" in frames.unusable[0][1]
    assert any(line.startswith("c.jpg: no_timestamp") for line in frames.report())


def test_a_frame_with_damaged_exif_is_named_with_the_reason_and_no_raw_warning(tmp_path):
    """An EXIF tag whose stated size runs past the EXIF block (a frame damaged on the
    card): Pillow warns and skips it; dirtcone gives the frame no_timestamp with that
    reason, and no raw Python warning escapes (the slow frame fuzz printed 88)."""
    import struct
    import warnings

    img = _textured()
    _save(tmp_path / "b.jpg", img, "2019:06:07 06:00:00")
    exif = Image.Exif()
    exif[270] = "x" * 100                               # ImageDescription, big-endian
    blob = exif.tobytes()
    at = blob.find(struct.pack(">HH", 270, 2))
    assert blob[6:8] == b"MM" and at > 0
    blob = blob[:at + 4] + struct.pack(">I", 0xFFFFF) + blob[at + 8:]   # its count
    Image.fromarray(img).save(tmp_path / "c.jpg", "JPEG", exif=blob)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # any warning fails the test
        frames = discover_frames(tmp_path, timestamp="exif")
    assert [f.name for f in frames.frames] == ["b.jpg"]
    (name, why), = [(p.name, why) for p, why in frames.unusable]
    assert name == "c.jpg" and why.startswith("no_timestamp")
    assert "c.jpg: its EXIF is damaged (Tag data larger than file" in why


def test_no_frame_with_a_time_is_an_error(tmp_path):
    _save(tmp_path / "c.jpg", _textured())
    with pytest.raises(InputDataError, match=r"no_timestamp.*c\.jpg.*no EXIF DateTimeOriginal"):
        discover_frames(tmp_path, timestamp="exif")


def test_bad_file_name_and_empty_folder(tmp_path):
    with pytest.raises(InputDataError, match="no JPEG, PNG or TIFF"):
        discover_frames(tmp_path, timestamp="IMG_%Y%m%d")
    _save(tmp_path / "holiday.png", _textured())
    with pytest.raises(InputDataError, match=r"holiday\.png.*does not match"):
        discover_frames(tmp_path, timestamp="IMG_%Y%m%d")
    # One stray file among good frames is skipped, not fatal.
    _save(tmp_path / "IMG_20190607.png", _textured())
    frames = discover_frames(tmp_path, timestamp="IMG_%Y%m%d")
    assert [f.name for f in frames.frames] == ["IMG_20190607.png"]
    assert frames.unusable[0][0].name == "holiday.png"
    assert frames.unusable[0][1].startswith("no_timestamp: holiday.png: file name does not")


def test_jpeg_decoded_strictly(tmp_path):
    """A JPEG cut in half with an end marker appended decodes half grey in OpenCV: it
    must be flagged; a valid JPEG with bytes after its end marker must not be."""
    good = tmp_path / "good.jpg"
    _save(good, _textured())
    data = good.read_bytes()
    half = tmp_path / "half.jpg"
    half.write_bytes(data[: len(data) // 2] + b"\xff\xd9")
    assert cv2.imread(str(half), cv2.IMREAD_GRAYSCALE) is not None  # OpenCV takes it
    with pytest.raises(FrameUnusable) as exc:
        read_gray(half)
    assert exc.value.flag == "truncated" and "half.jpg" in str(exc.value)
    trailing = tmp_path / "trailing.jpg"
    trailing.write_bytes(data + np.random.default_rng(0).integers(0, 256, 6000, np.uint8)
                         .tobytes())
    np.testing.assert_array_equal(read_gray(trailing), read_gray(good))
    np.testing.assert_array_equal(read_gray(good),
                                  cv2.imread(str(good), cv2.IMREAD_GRAYSCALE))


def test_corrupt_and_truncated_files_are_flagged_not_raised(tmp_path):
    good = tmp_path / "good.jpg"
    _save(good, _textured())
    assert read_gray(good).shape == (240, 320)
    truncated = tmp_path / "truncated.jpg"
    truncated.write_bytes(good.read_bytes()[:-600])
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG garbage" * 50)
    with pytest.raises(FrameUnusable) as exc:
        read_gray(truncated)
    assert exc.value.flag == "truncated"
    with pytest.raises(FrameUnusable) as exc:
        read_gray(corrupt)
    assert exc.value.flag == "unreadable"
    good.unlink()
    truncated.unlink()
    _save(tmp_path / "ok.jpg", _textured(), "2019:06:07 06:00:00")
    frames = discover_frames(tmp_path, timestamp="exif")
    assert [f.name for f in frames.frames] == ["ok.jpg"]
    assert frames.unusable[0][0].name == "corrupt.png"
    assert "unreadable" in frames.unusable[0][1]
    assert str(tmp_path) not in frames.unusable[0][1]  # the file's name, not its path


@pytest.fixture(scope="module")
def scene_frame():
    spec = SceneSpec(width=640, height=480, daylight=False)
    r = SceneRenderer(spec)
    img = r.camera_image(r.scene(12.0, [0.2, 0.2], 0.0, 0.5), np.eye(3))
    return np.clip(img.mean(axis=2), 0, 255).astype(np.uint8)


@pytest.mark.parametrize(("defect", "reason"), [
    (lambda im: im * 0.08, "dark"),
    (lambda im: im * 2.8, "over_exposed"),
    (lambda im: cv2.GaussianBlur(im, (0, 0), 3.0), "blurred"),
    (lambda im: 0.3 * im + 0.7 * 215, "low_contrast"),
])
def test_quality_checks_flag_each_defect(scene_frame, defect, reason):
    ref = frame_stats(scene_frame)
    bad = np.clip(defect(scene_frame.astype(np.float32)), 0, 255).astype(np.uint8)
    assert check_quality(frame_stats(bad), ref).startswith(reason)


@pytest.mark.parametrize("change", [
    lambda im: im * 0.75,                       # evening light: darker, still good
    lambda im: im * 1.2,                        # brighter exposure
    lambda im: 0.85 * im + 0.15 * 215,          # light haze
    lambda im: im + np.random.default_rng(1).normal(0, 3, im.shape),  # sensor noise
])
def test_quality_checks_accept_ordinary_changes(scene_frame, change):
    ref = frame_stats(scene_frame)
    img = np.clip(change(scene_frame.astype(np.float32)), 0, 255).astype(np.uint8)
    assert check_quality(frame_stats(img), ref) is None


def test_dim_frame_is_dark_only_when_too_dim_to_measure(scene_frame):
    """A dusk frame (0.15 of the light, median grey under 30) in which the scene still
    stands out is usable; a night frame (a twentieth, grey levels crushed into a few)
    and a dusk frame drowned in noise are dark."""
    ref = frame_stats(scene_frame)
    rng = np.random.default_rng(2)
    base = scene_frame.astype(np.float32)
    dusk = np.clip(base * 0.15 + rng.normal(0, 1.0, base.shape), 0, 255).astype(np.uint8)
    stats = frame_stats(dusk)
    assert stats.median < 30 and check_quality(stats, ref) is None
    night = np.clip(base * 0.05 + rng.normal(0, 1.0, base.shape), 0, 255).astype(np.uint8)
    assert check_quality(frame_stats(night), ref).startswith("dark")
    noisy = np.clip(base * 0.15 + rng.normal(0, 6.0, base.shape), 0, 255).astype(np.uint8)
    assert check_quality(frame_stats(noisy), ref).startswith("dark")
