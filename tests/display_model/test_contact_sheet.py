"""Contact sheet: exact tile positions, tone mapping, labels kept in their corner, PNG output."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.display_model.contact_sheet import (BACKGROUND, contact_sheet, label_box, save_png,
                                               tile_origin, to_srgb8)
from lfsim.errors import LfsimError


def _distinct_images(n, h, w):
    """View k is a flat grey (k + 1) / (n + 1) in linear units; alpha 1."""
    a = np.ones((n, h, w, 4), np.float32)
    a[..., :3] = ((np.arange(n) + 1) / (n + 1))[:, None, None, None]
    return a


def test_tile_positions_are_exact():
    n, h, w, pad, cols = 7, 5, 6, 2, 3
    images = _distinct_images(n, h, w)
    sheet = contact_sheet(images, columns=cols, labels=False, pad=pad, srgb=False)
    assert sheet.shape == (3 * (h + pad) + pad, cols * (w + pad) + pad, 3)
    covered = np.zeros(sheet.shape[:2], bool)
    for k in range(n):
        y, x = pad + (k // cols) * (h + pad), pad + (k % cols) * (w + pad)   # written out by hand
        assert tile_origin(k, cols, (h, w), pad) == (y, x)
        want = np.round((k + 1) / (n + 1) * 255)
        assert (sheet[y:y + h, x:x + w] == want).all()
        covered[y:y + h, x:x + w] = True
    assert (sheet[~covered] == BACKGROUND).all()                     # gaps and empty 9th/8th slots


def test_default_columns_and_downsample():
    images = _distinct_images(72, 6, 8)
    sheet = contact_sheet(images, labels=False, pad=0, downsample=2)
    assert sheet.shape == (8 * 3, 9 * 4, 3)                          # ceil(sqrt(72)) = 9 columns
    ramp = np.zeros((1, 4, 4, 4))
    ramp[0, :, :, 0] = np.arange(16).reshape(4, 4) / 15
    got = contact_sheet(ramp, labels=False, pad=0, downsample=2, srgb=False)[..., 0]
    blocks = ramp[0, :, :, 0].reshape(2, 2, 2, 2).mean(axis=(1, 3))
    np.testing.assert_array_equal(got, np.round(blocks * 255))


def test_srgb_encoding_and_clamp():
    x = np.array([-1.0, 0.0, 0.002, 0.5, 1.0, 7.0, np.nan])
    want = [0, 0, round(12.92 * 0.002 * 255), round((1.055 * 0.5 ** (1 / 2.4) - 0.055) * 255),
            255, 255, 0]
    assert to_srgb8(np.stack([x] * 3, -1))[:, 0].tolist() == want


def test_labels_stay_in_their_corner():
    n, h, w, pad = 4, 40, 60, 3
    images = _distinct_images(n, h, w)
    plain = contact_sheet(images, columns=2, labels=False, pad=pad)
    labelled = contact_sheet(images, columns=2, views=[10, 11, 12, 13], pad=pad)
    bh, bw = label_box((h, w))
    changed = (plain != labelled).any(-1)
    allowed = np.zeros_like(changed)
    for k in range(n):
        y, x = tile_origin(k, 2, (h, w), pad)
        allowed[y:y + bh, x:x + bw] = True
        assert changed[y:y + bh, x:x + bw].any()                     # every tile got its label
        assert (labelled[y:y + bh, x:x + bw] > 200).any()           # bright glyph pixels
    assert not (changed & ~allowed).any()
    custom = contact_sheet(images, columns=2, labels=["a", "b", "c", "dd"], pad=pad)
    assert (custom != labelled).any()


def test_bad_input():
    with pytest.raises(LfsimError, match="shape"):
        contact_sheet(np.zeros((4, 4, 4)))
    with pytest.raises(LfsimError, match="columns"):
        contact_sheet(np.zeros((2, 4, 4, 4)), columns=0)
    with pytest.raises(LfsimError, match="2 labels for 3 images"):
        contact_sheet(np.zeros((3, 4, 4, 4)), labels=["a", "b"])
    with pytest.raises(LfsimError, match="larger than"):
        contact_sheet(np.zeros((3, 4, 4, 4)), downsample=8)


def test_save_png_round_trip(tmp_path):
    from PIL import Image
    sheet = contact_sheet(_distinct_images(3, 8, 8), columns=3)
    path = save_png(tmp_path / "sheet.png", sheet)
    assert np.array_equal(np.asarray(Image.open(path)), sheet)
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]
    with pytest.raises(LfsimError, match="uint8"):
        save_png(tmp_path / "x.png", sheet.astype(np.float32))
