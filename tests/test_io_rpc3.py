"""RPC III time histories and drive files: round trips to the stated precision, every bad file refused with a
TargetError, and nothing written when a write fails.

The files are also parsed here by hand from the RPC III layout (128-byte header records, channels multiplexed in
groups), a reader independent of the rpc3-file package the module writes with.
"""

import contextlib
import csv
import io
import os

import numpy as np
import pytest
import rpc3 as rpc3_pkg

import studio.io.rpc3 as rio
from studio.errors import DimensionError, TargetError
from studio.io.drive import write_drive, write_predicted, write_signal_csv
from studio.io.rpc3 import read_rpc3, write_rpc3

NAMES = ("body_velocity", "body_acceleration", "wheel_force")
UNITS = ("m/s", "m/s^2", "1")


def _data(rng, N=5000, k=3):
    # magnitudes over many decades, signs mixed, plus an exact zero and a channel peak at the last sample
    x = rng.standard_normal((N, k)) * np.logspace(-3, 3, k)[None, :]
    x[7, 0] = 0.0
    x[-1, -1] = 4.0 * np.max(np.abs(x[:, -1]))
    return x


def _parse_by_hand(path):
    """Header dict and (N, k) samples, straight from the bytes (MTS RPC III layout)."""
    raw = path.read_bytes()
    recs = {}
    i = 0
    while True:
        key = raw[128 * i : 128 * i + 32].split(b"\0")[0].decode("latin-1")
        val = raw[128 * i + 32 : 128 * (i + 1)].split(b"\0")[0].decode("latin-1")
        if key:
            recs[key] = val
        i += 1
        if "NUM_PARAMS" in recs and i >= int(recs["NUM_PARAMS"]):
            break
    k, ppg = int(recs["CHANNELS"]), int(recs["PTS_PER_GROUP"])
    dtype = "<i2" if recs["DATA_TYPE"] == "SHORT_INTEGER" else "<f4"
    body = np.frombuffer(raw[512 * int(recs["NUM_HEADER_BLOCKS"]) :], dtype=dtype)
    chans = body.reshape(-1, k, ppg).transpose(1, 0, 2).reshape(k, -1)[:, : int(recs["SAMPLES"])].T.astype(float)
    if dtype == "<i2":
        chans = chans * np.array([float(recs[f"SCALE.CHAN_{j}"]) for j in range(1, k + 1)])[None, :]
    return recs, chans


# ----------------------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("ts", [1e-5, 0.005, 1.0 / 3.0, 2.0**-11])
@pytest.mark.parametrize("N", [1, 2048, 5000])
def test_float32_round_trip(tmp_path, ts, N):
    rng = np.random.default_rng(N)
    x = _data(rng, N=max(N, 8))[:N]
    path = write_rpc3(tmp_path / "drive.tim", x, names=NAMES, units=UNITS, ts=ts)
    assert path == tmp_path / "drive.tim" and sorted(os.listdir(tmp_path)) == ["drive.tim"]
    t, y, info = read_rpc3(path, channels=NAMES, ts=ts)
    # exactly the float32 rounding of every sample: |x̂ - x| <= 2^-24 |x|
    assert np.array_equal(y, x.astype(np.float32).astype(float))
    assert np.all(np.abs(y - x) <= 2.0**-24 * np.abs(x))
    assert info.Ts == ts and np.array_equal(t, np.arange(N) * ts)
    assert info.channels == NAMES and info.units == UNITS and info.storage == "float32"
    assert info.n_samples == N and info.time_type == "RESPONSE" and info.notes == ()
    # second reader: the bytes themselves
    recs, z = _parse_by_hand(path)
    assert np.array_equal(z, y)
    assert float(recs["DELTA_T"]) == ts and "." in recs["DELTA_T"]
    assert [recs[f"DESC.CHAN_{j}"] for j in (1, 2, 3)] == list(NAMES)


def test_int16_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    x = _data(rng)
    x[:, 1] = 0.0  # an all-zero channel: scale 1, stored exactly
    write_rpc3(tmp_path / "r.rsp", x, names=NAMES, units=UNITS, ts=0.002, storage="int16")
    _, y, info = read_rpc3(tmp_path / "r.rsp", ts=0.002)
    # independent quantiser: SCALE = max|x| / 32752, nearest integer, float32 result
    s = np.max(np.abs(x), axis=0) / (2**15 - 16)
    s[s == 0] = 1.0
    ref = (np.round(x / s).astype(np.int16) * s).astype(np.float32).astype(float)
    assert np.array_equal(y, ref)
    full_scale = np.max(np.abs(x), axis=0)
    err = np.abs(y - x)
    assert np.all(err <= full_scale / 65504 + 2.0**-23 * np.abs(x))
    # the bound is reached (to 1 %): half a step of 1/32752 of full scale
    assert np.max(err[:, 0] / full_scale[0]) > 0.99 / 65504
    assert np.all(y[:, 1] == 0.0)
    assert info.storage == "int16" and np.array_equal(info.quantum, s)
    _, z = _parse_by_hand(tmp_path / "r.rsp")
    assert np.allclose(z, y, rtol=2.0**-23, atol=0)


def test_int16_scale_without_decimal_point_reads(tmp_path):
    """max|x| = 0.32752 gives SCALE = 1e-05 exactly, whose str() has no '.' and would come back as text."""
    x = np.linspace(-0.32752, 0.32752, 101)[:, None]
    write_rpc3(tmp_path / "a.rsp", x, names=["a"], units=["m"], ts=1e-4, storage="int16")
    recs, _ = _parse_by_hand(tmp_path / "a.rsp")
    assert float(recs["SCALE.CHAN_1"]) == 0.32752 / 32752 and "." in recs["SCALE.CHAN_1"]
    _, y, _ = read_rpc3(tmp_path / "a.rsp")
    assert np.max(np.abs(y - x)) <= 0.32752 / 65504 + 2.0**-23 * 0.33


def test_selection_order_and_all_channels(tmp_path):
    x = _data(np.random.default_rng(2), N=300)
    write_rpc3(tmp_path / "r.rsp", x, names=NAMES, units=UNITS, ts=0.01)
    _, y, info = read_rpc3(tmp_path / "r.rsp", channels=["wheel_force", "body_velocity"])
    assert np.array_equal(y, x[:, [2, 0]].astype(np.float32).astype(float))
    assert info.channels == ("wheel_force", "body_velocity") and info.units == ("1", "m/s")
    assert info.file_channels == NAMES
    _, y_all, info_all = read_rpc3(tmp_path / "r.rsp")
    assert info_all.channels == NAMES and y_all.shape == (300, 3)
    assert not y.flags.writeable


def test_drive_time_type_and_overwrite(tmp_path):
    p = tmp_path / "d.tim"
    write_rpc3(p, np.ones((10, 1)), names=["x_0"], units=["m"], ts=0.005, time_type="DRIVE")
    write_rpc3(p, 2 * np.ones((20, 1)), names=["x_0"], units=["m"], ts=0.005, time_type="DRIVE")
    _, y, info = read_rpc3(p)
    assert info.time_type == "DRIVE" and y.shape == (20, 1) and np.all(y == 2.0)
    assert sorted(os.listdir(tmp_path)) == ["d.tim"]


def test_no_progress_bar(tmp_path, capfd):
    write_rpc3(tmp_path / "q.tim", np.ones((5000, 2)), names=["a", "b"], units=["", ""], ts=0.001)
    read_rpc3(tmp_path / "q.tim")
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert rio._rpc3_module.progressbar is True  # the library's switch is restored


# ------------------------------------------------------------------------------------------------ bad files


@pytest.fixture
def good(tmp_path):
    x = _data(np.random.default_rng(3), N=3000)
    return write_rpc3(tmp_path / "good.rsp", x, names=NAMES, units=UNITS, ts=0.005)


def test_missing_channel_lists_the_files_channels(good):
    with pytest.raises(TargetError, match=r"no channel\(s\) \['sprung_mass'\].*body_velocity.*wheel_force"):
        read_rpc3(good, channels=["body_velocity", "sprung_mass"])


def test_channel_requested_twice(good):
    with pytest.raises(TargetError, match="more than once"):
        read_rpc3(good, channels=["body_velocity", "body_velocity"])
    with pytest.raises(TargetError, match="sequence of channel names"):
        read_rpc3(good, channels="body_velocity")


def test_ambiguous_channel(tmp_path):
    p = tmp_path / "dup.rsp"
    chans = [rpc3_pkg.Channel("a", "m", dt=0.01, data=np.full(10, v)) for v in (1.0, 0.0)]
    with contextlib.redirect_stderr(io.StringIO()):
        rpc3_pkg.write(str(p), chans, datatype=float)
    with pytest.raises(TargetError, match="several channels named"):
        read_rpc3(p, channels=["a"])


@pytest.mark.parametrize("ts", [0.001, 0.00500001])
def test_different_time_step(good, ts):
    with pytest.raises(TargetError, match=r"DELTA_T = 0\.005 s, expected ts"):
        read_rpc3(good, ts=ts)


def test_time_step_within_tolerance(good):
    _, _, info = read_rpc3(good, ts=0.005 * (1 + 1e-8))
    assert info.Ts == 0.005


@pytest.mark.parametrize("keep", [3000, 600, 1])
def test_truncated(good, keep):
    raw = good.read_bytes()
    good.write_bytes(raw[: len(raw) - keep] if keep > 1 else raw[:300])
    with pytest.raises(TargetError, match="truncated"):
        read_rpc3(good)


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n" + bytes(3000), os.urandom(4096), b"t,y\n0,1\n"])
def test_not_rpc(tmp_path, content):
    p = tmp_path / "x.rsp"
    p.write_bytes(content)
    with pytest.raises(TargetError, match="not an RPC III time history"):
        read_rpc3(p)


def test_empty_file(tmp_path):
    (tmp_path / "e.rsp").write_bytes(b"")
    with pytest.raises(TargetError, match="empty"):
        read_rpc3(tmp_path / "e.rsp")


def test_damaged_header(good):
    raw = bytearray(good.read_bytes())
    i = raw.find(b"DELTA_T")
    raw[i : i + 7] = b"DELTA_X"  # the sampling time record is gone
    good.write_bytes(bytes(raw))
    with pytest.raises(TargetError, match="not a readable RPC III.*DELTA_T"):
        read_rpc3(good)


def test_unreadable(tmp_path):
    with pytest.raises(TargetError, match="does not exist"):
        read_rpc3(tmp_path / "nope.tim")
    with pytest.raises(TargetError, match="not a regular file"):
        read_rpc3(tmp_path)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="file permissions do not stop root")
def test_no_permission(good):
    good.chmod(0)
    try:
        with pytest.raises(TargetError, match="cannot read"):
            read_rpc3(good)
    finally:
        good.chmod(0o644)


def test_nan_sample(good):
    raw = bytearray(good.read_bytes())
    recs, _ = _parse_by_hand(good)
    start = 512 * int(recs["NUM_HEADER_BLOCKS"])
    raw[start + 4 * 10 : start + 4 * 11] = np.array([np.nan], "<f4").tobytes()  # channel 1, sample 10
    good.write_bytes(bytes(raw))
    with pytest.raises(TargetError, match="NaN/inf samples.*sample 10.*body_velocity"):
        read_rpc3(good)


def test_extra_bytes_become_a_note_not_a_warning(good):
    with good.open("ab") as fh:
        fh.write(b"\0" * 100)
    _, y, info = read_rpc3(good)  # warnings are errors in the test run
    assert y.shape == (3000, 3) and any("extra bytes" in n for n in info.notes)


# ------------------------------------------------------------------------------------- failed writes leave nothing


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(data=np.full((5, 3), np.nan)), TargetError, "NaN"),
        (dict(data=np.ones((5, 2))), DimensionError, r"expected \(N, 3\)"),
        (dict(data=np.ones((0, 3))), TargetError, "at least one sample"),
        (dict(data=np.full((5, 3), 1e39)), TargetError, "float32 range"),
        (dict(names=["a", "a", "b"]), TargetError, "unique"),
        (dict(names=["a", "b", " c"]), TargetError, "blanks"),
        (dict(names=["a", "b", "Kraft_\u2192"]), TargetError, "Latin-1"),
        (dict(names=["a", "b", "c" * 97]), TargetError, "97 bytes"),
        (dict(names=["a", "b", ""]), TargetError, "empty name"),
        (dict(names="abc"), TargetError, "sequence"),
        (dict(units=["m", "m"]), DimensionError, "2 given for 3"),
        (dict(ts=0.0), TargetError, "positive"),
        (dict(ts=float("nan")), TargetError, "positive"),
        (dict(storage="int8"), TargetError, "storage"),
        (dict(time_type="MULT_DRIVE"), TargetError, "time_type"),
    ],
)
def test_bad_write_leaves_nothing(tmp_path, kwargs, exc, match):
    args = dict(data=np.ones((5, 3)), names=NAMES, units=UNITS, ts=0.01) | kwargs
    data = args.pop("data")
    with pytest.raises(exc, match=match):
        write_rpc3(tmp_path / "drive.tim", data, **args)
    assert os.listdir(tmp_path) == []


def test_missing_folder(tmp_path):
    with pytest.raises(TargetError, match="does not exist"):
        write_rpc3(tmp_path / "no" / "drive.tim", np.ones((5, 1)), names=["a"], units=["m"], ts=0.01)


def test_failure_inside_the_writer_keeps_the_old_file(tmp_path, monkeypatch):
    p = tmp_path / "drive.tim"
    write_rpc3(p, np.ones((5, 1)), names=["a"], units=["m"], ts=0.01)
    before = p.read_bytes()

    def disk_full(path, channels, **kw):
        with open(path, "wb") as fh:
            fh.write(b"FORMAT\0\0 half a file")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rpc3_pkg, "write", disk_full)
    with pytest.raises(TargetError, match="No space left"):
        write_rpc3(p, np.zeros((5, 1)), names=["a"], units=["m"], ts=0.01)
    assert os.listdir(tmp_path) == ["drive.tim"] and p.read_bytes() == before


def test_file_that_does_not_read_back_is_not_kept(tmp_path, monkeypatch):
    real = rpc3_pkg.write

    def off_by_a_bit(path, channels, **kw):
        for ch in channels:
            ch.data = ch.data * (1 + 1e-3)
        real(path, channels, **kw)

    monkeypatch.setattr(rpc3_pkg, "write", off_by_a_bit)
    with pytest.raises(TargetError, match="does not read back"):
        write_rpc3(tmp_path / "d.tim", np.ones((5, 1)), names=["a"], units=["m"], ts=0.01)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------------------------ drive files


def _read_csv(path):
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(c) for c in r] for r in rows[1:]])


def test_drive_files(tmp_path):
    rng = np.random.default_rng(4)
    u = rng.standard_normal((777, 2)) * [1e-3, 50.0]
    u[0, 0] = 0.1  # repr keeps 0.1 (not 0.10000000000000001)
    files = write_drive(tmp_path, u, names=["x_0", "F_act"], units=["m", "N"], ts=0.005)
    assert files.csv == tmp_path / "drive.csv" and files.tim == tmp_path / "drive.tim"
    assert sorted(os.listdir(tmp_path)) == ["drive.csv", "drive.tim"]
    header, table = _read_csv(files.csv)
    assert header == ["t [s]", "x_0 [m]", "F_act [N]"]
    assert np.array_equal(table[:, 1:], u)  # full precision
    assert np.array_equal(table[:, 0], np.arange(777) * 0.005)
    assert files.csv.read_text().splitlines()[1].split(",")[1] == "0.1"
    t, y, info = read_rpc3(files.tim, channels=["x_0", "F_act"], ts=0.005)
    assert np.array_equal(y, u.astype(np.float32).astype(float))
    assert info.time_type == "DRIVE" and info.units == ("m", "N")


def test_drive_failure_leaves_neither_file(tmp_path):
    with pytest.raises(TargetError, match="Latin-1"):
        write_drive(tmp_path, np.ones((10, 1)), names=["x_0"], units=["\u00b5m\u2192"], ts=0.005)
    assert os.listdir(tmp_path) == []
    with pytest.raises(TargetError, match="time column"):
        write_drive(tmp_path, np.ones((10, 1)), names=["t"], units=["m"], ts=0.005)
    with pytest.raises(TargetError, match="does not exist"):
        write_drive(tmp_path / "missing", np.ones((10, 1)), names=["x_0"], units=["m"], ts=0.005)
    assert os.listdir(tmp_path) == []


def test_predicted_responses(tmp_path):
    rng = np.random.default_rng(5)
    ym, ys = rng.standard_normal((300, 2)), rng.standard_normal((300, 2))
    files = write_predicted(tmp_path, model=ym, system=ys, names=["body_velocity", "body_acceleration"], ts=0.005)
    for path, y in ((files.model, ym), (files.system, ys)):
        header, table = _read_csv(path)
        assert header == ["t", "body_velocity", "body_acceleration"]
        assert np.array_equal(table[:, 1:], y) and np.array_equal(table[:, 0], np.arange(300) * 0.005)
    with pytest.raises(DimensionError, match="same samples"):
        write_predicted(tmp_path, model=ym, system=ys[:10], names=["a", "b"], ts=0.005)


@pytest.mark.parametrize(
    "names, data, match",
    [(["a,b"], np.ones((3, 1)), "comma"), (["a", "a"], np.ones((3, 2)), "repeat"),
     (["a"], np.array([[1.0], [np.inf]]), "NaN/inf"), (["a"], np.ones((3, 2)), r"expected \(N, 1\)")],
)
def test_signal_csv_refuses(tmp_path, names, data, match):
    with pytest.raises((TargetError, DimensionError), match=match):
        write_signal_csv(tmp_path / "s.csv", data, names=names, ts=0.01)
    assert os.listdir(tmp_path) == []
