"""Bounded inputs: size limits on station logs, netCDF files and frames (the override named
in the message), messages that quote at most 200 characters of a line, one bad frame that
is that frame's flag, site files that are not UTF-8 or nest too deeply refused cleanly
(reliability review 2, findings 7, 8, 12)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from PIL import Image

from dirtcone.cli import main
from dirtcone.config import load_toml
from dirtcone.errors import ConfigError, InputDataError
from dirtcone.timelapse.frames import FrameUnusable, discover_frames, read_gray

REPO = Path(__file__).resolve().parents[1]
AWS = REPO / "sample_data" / "aws_demo"
TL = REPO / "sample_data" / "timelapse_demo"


def _weather_site(tmp_path: Path, station: bytes | None = None, *, sparse: int = 0,
                  fmt: str = "toa5") -> Path:
    shutil.copy(AWS / "site.toml", tmp_path / "site.toml")
    st = tmp_path / "station.dat"
    if sparse:
        st.touch()
        os.truncate(st, sparse)
    else:
        st.write_bytes(station if station is not None else (AWS / "station.dat").read_bytes())
    if fmt != "toa5":
        text = (tmp_path / "site.toml").read_text().replace('format = "toa5"',
                                                            f'format = "{fmt}"')
        (tmp_path / "site.toml").write_text(text)
    return tmp_path / "site.toml"


def _weather(capsys, site: Path, out: Path) -> tuple[int, str]:
    rc = main(["weather", str(site), "--out", str(out)])
    captured = capsys.readouterr()
    return rc, captured.err


@pytest.mark.parametrize("fmt", ["toa5", "netcdf"])
def test_a_huge_station_file_is_refused_before_it_is_read(tmp_path, capsys, fmt):
    site = _weather_site(tmp_path, sparse=1 << 30, fmt=fmt)       # 1 GiB of NUL, sparse
    rc, err = _weather(capsys, site, tmp_path / "w.nc")
    assert rc == 2 and "Traceback" not in err
    assert "over the 512 MB" in err and "DIRTCONE_MAX_INPUT_MB" in err, err
    assert len(err) < 1000
    assert not (tmp_path / "w.nc").exists()


def test_the_limit_is_raised_by_the_variable_it_names(tmp_path, capsys, monkeypatch):
    site = _weather_site(tmp_path)
    monkeypatch.setenv("DIRTCONE_MAX_INPUT_MB", "0.01")
    rc, err = _weather(capsys, site, tmp_path / "w.nc")
    assert rc == 2 and "over the 0.01 MB" in err
    monkeypatch.setenv("DIRTCONE_MAX_INPUT_MB", "100")
    assert _weather(capsys, site, tmp_path / "w.nc")[0] == 0


def test_a_message_quotes_at_most_200_characters_of_a_line(tmp_path, capsys):
    site = _weather_site(tmp_path, b"\x00" * 100_000 + b"\n" + b"x,y\n" * 10)
    rc, err = _weather(capsys, site, tmp_path / "w.nc")
    assert rc == 2 and "Traceback" not in err
    assert "more characters" in err and len(err) < 2000, len(err)


# ----------------------------------------------------------------------------- frames

def _bomb(src: Path, dest: Path) -> Path:
    """A copy of a JPEG whose SOF header claims 60000 x 60000 px."""
    data = bytearray(src.read_bytes())
    i = next(i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] in
             (0xC0, 0xC1, 0xC2))
    data[i + 5:i + 9] = (60000).to_bytes(2, "big") * 2
    dest.write_bytes(bytes(data))
    return dest


def _exif_9999(src: Path, dest: Path) -> Path:
    img = Image.open(src)
    exif = img.getexif()
    exif[306] = "9999:12:31 23:59:59"
    exif.get_ifd(0x8769)[36867] = "9999:12:31 23:59:59"
    img.save(dest, exif=exif, quality=95)
    return dest


@pytest.fixture()
def frames(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    good = sorted((TL / "frames").iterdir())[:4]
    for p in good:
        shutil.copy(p, folder / p.name)
    bomb = _bomb(good[1], folder / "IMG_bomb.jpg")
    late = _exif_9999(good[2], folder / "IMG_x.jpg")
    return folder, bomb, late


def test_a_bomb_header_and_a_year_9999_are_each_that_frames_flag(frames):
    folder, bomb, _ = frames
    found = discover_frames(folder, timestamp="exif", timezone="Europe/Paris")
    assert len(found.frames) == 4
    why = {p.name: w for p, w in found.unusable}
    assert why["IMG_bomb.jpg"].startswith("too_large:") and "60000x60000" in \
        why["IMG_bomb.jpg"] and "DIRTCONE_MAX_FRAME_MPIX" in why["IMG_bomb.jpg"]
    assert why["IMG_x.jpg"].startswith("no_timestamp:") and "9999" in why["IMG_x.jpg"]
    with pytest.raises(FrameUnusable, match="too_large"):
        read_gray(bomb)


def test_pick_on_a_bomb_frame_is_a_clear_error(frames, tmp_path, capsys):
    _, bomb, _ = frames
    rc = main(["pick", str(bomb), "--out", str(tmp_path / "p.html")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "cv2.error" not in err
    assert "IMG_bomb.jpg" in err and "60000x60000" in err, err


def test_track_goes_on_past_the_bad_frames(frames, tmp_path, capsys):
    _ = frames
    site = tmp_path / "site.toml"
    site.write_text((TL / "site.toml").read_text())
    rc = main(["track", str(site), "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert rc == 0, err
    stab = (tmp_path / "out" / "stabilization.csv").read_text()
    assert "IMG_bomb.jpg" in stab and "too_large" in stab


# ------------------------------------------------------------------------- site files

@pytest.mark.parametrize(("data", "message"), [
    ('[site]\nname = "c\xf4ne"\n'.encode("latin-1"),
     r"line 2, column 10: byte 0xf4 is not UTF-8 \(in Latin-1 / Windows-1252 it is 'ô'\)"),
    ('[site]\nname = "x"\n'.encode("utf-16"), r"saved as UTF-16"),
    (b"y = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", r"nested more than 32 deep"),
    (b"y = " + b"[" * 20_000 + b"\n", r"nested more than 32 deep"),
])
def test_a_site_file_that_cannot_be_read_is_named(tmp_path, data, message):
    p = tmp_path / "site.toml"
    p.write_bytes(data)
    with pytest.raises(ConfigError, match=message):
        load_toml(p)


def test_a_utf8_byte_order_mark_is_read(tmp_path):
    p = tmp_path / "site.toml"
    p.write_bytes(b'\xef\xbb\xbf[site]\nname = "x"\n')
    assert load_toml(p) == {"site": {"name": "x"}}


def test_a_latin1_site_file_is_a_clear_error_in_the_cli(tmp_path, capsys):
    p = tmp_path / "site.toml"
    p.write_bytes(('[site]\nname = "c\xf4ne"\n').encode("latin-1"))
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "--check"]) == 2
    err = capsys.readouterr().err
    assert "not UTF-8" in err and "Traceback" not in err


def test_input_data_error_is_still_an_input_data_error(tmp_path):
    from dirtcone.io import reading

    p = tmp_path / "x.dat"
    p.write_text("x")
    with pytest.raises(InputDataError, match=r"more characters"):
        with reading(p, "the log"):
            raise InputDataError("found " + repr("a" * 5000), path=p)
