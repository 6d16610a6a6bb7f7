"""The runner's edge cases: a study without a sweep (one configuration, no configuration
dimensions), a resume against another study refused, region writes landing at their index."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.cli import main

pytestmark = pytest.mark.slow

STUDY = """
metrics = ["psnr"]
[volume]
store = "{store}"
[display]
preset = "small"
[display.set]
"projectors.resolution" = [24, 18]
{sweep}
[observers]
kind = "list"
positions = [[0.0, 0.1, 2.0], [0.1, 0.1, 2.2]]
resolution = [24, 14]
"""


def _study(tmp_path, store, sweep=""):
    p = tmp_path / f"s{abs(hash(sweep))}.toml"
    p.write_text(STUDY.format(store=store, sweep=sweep))
    return str(p)


def _open(out):
    import xarray as xr

    with xr.open_zarr(out / "results.zarr") as ds:
        return ds.load()


def test_one_configuration_study(hydrogen_store, tmp_path):
    out = tmp_path / "one"
    assert main(["study", _study(tmp_path, hydrogen_store), "-o", str(out), "--workers", "0",
                 "--no-progress", "--no-report"]) == 0
    ds = _open(out)
    assert dict(ds.sizes) == {"observer": 2, "eye": 1} and bool(ds["done"])
    assert np.isfinite(ds["psnr"]).all() and ds.attrs["config_dims"] == []


def test_region_writes_land_at_their_index_and_resume_refuses_another_study(
        hydrogen_store, tmp_path, capsys):
    """Each configuration's values sit at its own index: the h = 0 configuration (one
    perspective for every eye) scores differently from h = 1, wherever the writes landed."""
    sweep = '[sweep]\n"observer.h" = [0.0, 1.0]\n"projectors.count" = [8]\n'
    study = _study(tmp_path, hydrogen_store, sweep)
    out = tmp_path / "two"
    assert main(["study", study, "-o", str(out), "--workers", "0", "--no-progress",
                 "--no-report"]) == 0
    ds = _open(out)
    # the same configuration run alone (no sweep, h set) lands on the same numbers
    alone = tmp_path / "alone"
    text = STUDY.format(store=hydrogen_store, sweep="").replace(
        '"projectors.resolution" = [24, 18]', '"projectors.resolution" = [24, 18]\n"observer.h" = 0.0\n"projectors.count" = 8')
    (tmp_path / "alone.toml").write_text(text)
    assert main(["study", str(tmp_path / "alone.toml"), "-o", str(alone), "--workers", "0",
                 "--no-progress", "--no-report"]) == 0
    np.testing.assert_array_equal(_open(alone)["psnr"].values, ds["psnr"].sel(observer_h=0.0).values[0])
    assert not np.allclose(ds["psnr"].sel(observer_h=0.0), ds["psnr"].sel(observer_h=1.0))
    other = _study(tmp_path, hydrogen_store, '[sweep]\n"observer.h" = [0.5]\n')
    capsys.readouterr()
    assert main(["study", other, "-o", str(out), "--resume"]) == 2
    assert "holds another study" in capsys.readouterr().err
