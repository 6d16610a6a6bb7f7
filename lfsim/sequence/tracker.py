"""6-DOF tracker logs (an IS-900-like stream) read, validated and resampled to frame times.

The log is CSV with a header row naming exactly these columns, in any order::

    time,device,x,y,z,qx,qy,qz,qw,buttons

time in seconds (non-decreasing per device), position in metres (the tracker's frame),
orientation a unit quaternion ``[qx, qy, qz, qw]`` (norm within 1e-2 of 1: trackers round), and
buttons an integer bit mask. Devices interleave freely. Resampling: position linear in time,
orientation by slerp, buttons the last sample at or before the frame (held before the first and
after the last sample).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .interpolate import positions, rotations

COLUMNS = ("time", "device", "x", "y", "z", "qx", "qy", "qz", "qw", "buttons")


@dataclass(frozen=True)
class DeviceTrack:
    """One device's samples: time (N,), position (N, 3), quaternion (N, 4), buttons (N,)."""

    name: str
    time: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    buttons: np.ndarray

    def at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(positions (M, 3), quaternions (M, 4), buttons (M,))`` at times ``t``."""
        t = np.atleast_1d(np.asarray(t, float))
        keep = np.concatenate([np.diff(self.time) > 0, [True]])   # repeated times: the last
        times = self.time[keep]
        p = positions(times, self.position[keep], t)
        q = rotations(times, self.quaternion[keep], t)
        i = np.clip(np.searchsorted(self.time, t, side="right") - 1, 0, len(self.time) - 1)
        return p, q, self.buttons[i]


def read_log(path) -> dict[str, DeviceTrack]:
    """Every device's track from a log file (see the module docstring); bad rows are one error
    naming the line."""
    path = Path(path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise LfsimError(f"cannot read tracker log {path}: {e}") from None
    if not rows or sorted(c.strip() for c in rows[0]) != sorted(COLUMNS):
        raise LfsimError(f"{path}: the first row must name the columns {','.join(COLUMNS)}")
    col = {c.strip(): i for i, c in enumerate(rows[0])}
    samples: dict[str, list] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(COLUMNS):
            raise LfsimError(f"{path}:{line}: {len(row)} fields, expected {len(COLUMNS)}")
        try:
            t = float(row[col["time"]])
            xyz = [float(row[col[c]]) for c in ("x", "y", "z")]
            q = [float(row[col[c]]) for c in ("qx", "qy", "qz", "qw")]
            buttons = int(row[col["buttons"]])
        except ValueError:
            raise LfsimError(f"{path}:{line}: time, x, y, z, qx..qw must be numbers and buttons "
                             "an integer") from None
        if not np.isfinite([t, *xyz, *q]).all():
            raise LfsimError(f"{path}:{line}: non-finite value")
        n = float(np.linalg.norm(q))
        if abs(n - 1) > 1e-2:
            raise LfsimError(f"{path}:{line}: quaternion {q} has norm {n:.4g}; the orientation "
                             "must be a unit quaternion [qx, qy, qz, qw]")
        if buttons < 0:
            raise LfsimError(f"{path}:{line}: buttons {buttons} must be a bit mask >= 0")
        device = row[col["device"]].strip()
        if not device:
            raise LfsimError(f"{path}:{line}: empty device name")
        prev = samples.setdefault(device, [])
        if prev and t < prev[-1][0]:
            raise LfsimError(f"{path}:{line}: time {t:g} s of device {device!r} is before its "
                             f"previous sample ({prev[-1][0]:g} s); times must not decrease")
        prev.append((t, *xyz, *(np.asarray(q) / n), buttons))
    if not samples:
        raise LfsimError(f"{path}: no samples")
    return {d: _track(d, np.array(s, float)) for d, s in samples.items()}


def _track(name: str, a: np.ndarray) -> DeviceTrack:
    return DeviceTrack(name, a[:, 0], a[:, 1:4], a[:, 4:8], a[:, 8].astype(np.int64))


def check_devices(tracks: dict, mapping: dict, where: str) -> None:
    """Every mapped device has samples in the log."""
    missing = sorted(set(mapping) - set(tracks))
    if missing:
        raise LfsimError(f"{where}: device(s) {', '.join(missing)} mapped but not in the log "
                         f"(it has {', '.join(sorted(tracks))})")
