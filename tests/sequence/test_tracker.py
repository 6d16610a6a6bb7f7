"""Tracker logs: parsing, validation, resampling."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.sequence.tracker import read_log

HEADER = "time,device,x,y,z,qx,qy,qz,qw,buttons\n"


def write(tmp_path, rows, header=HEADER):
    p = tmp_path / "log.csv"
    p.write_text(header + "".join(r + "\n" for r in rows))
    return p


def test_interleaved_devices_resampled(tmp_path):
    s = np.sin(np.pi / 4)
    log = read_log(write(tmp_path, [
        "0.0,wand,0,0,0,0,0,0,1,0", "0.0,head,0,1.7,0.5,0,0,0,1,0",
        f"1.0,wand,1,2,3,0,0,{s},{s},1", "2.0,head,0,1.7,0.7,0,0,0,1,2"]))
    assert set(log) == {"wand", "head"}
    p, q, b = log["wand"].at([0.5, 2.0])
    np.testing.assert_allclose(p, [[0.5, 1, 1.5], [1, 2, 3]])
    np.testing.assert_allclose(q[0], [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-12)
    assert list(b) == [0, 1]                                 # the last sample at or before
    p, _, b = log["head"].at([1.0, -1.0])
    np.testing.assert_allclose(p, [[0, 1.7, 0.6], [0, 1.7, 0.5]])
    assert list(b) == [0, 0]


def test_columns_in_any_order(tmp_path):
    log = read_log(write(tmp_path, ["1,2,3,w,0.5,0,0,0,1,0"],
                         header="x,y,z,device,time,qx,qy,qz,qw,buttons\n"))
    p, _, _ = log["w"].at([0.0])
    np.testing.assert_allclose(p, [[1, 2, 3]])


@pytest.mark.parametrize("rows, words", [
    (["0,w,0,0,0,0,0,0,2,0"], "unit quaternion"),
    (["1,w,0,0,0,0,0,0,1,0", "0.5,w,0,0,0,0,0,0,1,0"], "must not decrease"),
    (["0,w,0,0,0,0,0,0,1"], "fields"),
    (["0,w,a,0,0,0,0,0,1,0"], "numbers"),
    (["0,w,nan,0,0,0,0,0,1,0"], "non-finite"),
    (["0,,0,0,0,0,0,0,1,0"], "device"),
    (["0,w,0,0,0,0,0,0,1,-1"], "bit mask"),
    ([], "no samples"),
])
def test_bad_logs(tmp_path, rows, words):
    with pytest.raises(LfsimError, match=words):
        read_log(write(tmp_path, rows))


def test_bad_header(tmp_path):
    with pytest.raises(LfsimError, match="first row"):
        read_log(write(tmp_path, ["0,w,0,0,0,0,0,0,1,0"], header="t,d,x,y,z\n"))
