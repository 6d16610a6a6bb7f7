"""``lfsim info`` states the store's unit and space; ``--json`` on ``lfsim study`` and
``lfsim sequence`` prints the summary record, and nothing else, on stdout (issue 14)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.cli import main


def _nifti_store(tmp_path, capsys):
    """A patient-frame store: the affine runs i -> inferior, j -> left, k -> anterior."""
    import nibabel as nib

    affine = np.array([[0.0, -1.5, 0, 15], [0, 0, 1.0, -8], [-2.0, 0, 0, 24], [0, 0, 0, 1]])
    vol = np.zeros((16, 12, 8), np.uint8)
    vol[2:6, 3:9, 2:6] = 200
    nib.save(nib.Nifti1Image(vol, affine), tmp_path / "p.nii")
    out = tmp_path / "p.lfs"
    assert main(["preprocess", str(tmp_path / "p.nii"), "-o", str(out), "--brick", "8",
                 "--unit", "mm", "-q"]) == 0
    capsys.readouterr()
    return out, affine


def test_info_prints_unit_and_patient_axes(tmp_path, capsys):
    import nibabel as nib

    store, affine = _nifti_store(tmp_path, capsys)
    assert main(["info", str(store), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["unit"] == "millimeter" and info["space"] == "RAS"
    assert info["axes"] == "".join(nib.aff2axcodes(affine)) == "ILA"     # nibabel's own reading
    assert np.asarray(info["orientation"]).shape == (3, 3)
    assert main(["info", str(store)]) == 0
    text = capsys.readouterr().out
    assert "unit       millimeter" in text and "RAS (patient), array x,y,z run I/L/A" in text


def test_info_of_a_store_without_a_frame(neghip_store, capsys):
    assert main(["info", str(neghip_store.path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["space"] is None and info["axes"] == "+x,+y,+z"
    assert main(["info", str(neghip_store.path)]) == 0
    assert "the file's own (no patient frame)" in capsys.readouterr().out


def test_sequence_json_is_the_summary(tmp_path, neghip_store, capsys):
    seq = tmp_path / "s.toml"
    seq.write_text(f'store = "{neghip_store.path}"\nfps = 4\nduration = 0.5\n'
                   "[camera]\nwidth = 16\nheight = 12\n"
                   "[working_set]\nvoxels_per_pixel = 4.0\ncache_bytes = 8_000_000\n")
    out = tmp_path / "out"
    assert main(["sequence", str(seq), "-o", str(out), "--json", "-q"]) == 0
    record = json.loads(capsys.readouterr().out)       # stdout is the JSON only
    stats = json.loads((out / "stats.json").read_text())
    assert record == {"output": str(out), "video": None, **stats}
    assert record["frames"] == 2


@pytest.mark.slow
def test_study_json_is_the_summary_record(tmp_path, neghip_store, capsys):
    study = tmp_path / "s.toml"
    study.write_text(f'metrics = ["psnr"]\n[volume]\nstore = "{neghip_store.path}"\n'
                     '[display]\npreset = "small"\n[display.set]\n'
                     '"projectors.resolution" = [24, 18]\n'
                     '[observers]\nkind = "list"\npositions = [[0.0, 0.1, 2.0]]\n'
                     'resolution = [24, 14]\n'
                     '[[checks]]\nmetric = "psnr"\nmin = 1000.0\n')
    out = tmp_path / "o"
    rc = main(["study", str(study), "-o", str(out), "--workers", "0", "--no-report", "--json",
               "--check", "-q"])
    captured = capsys.readouterr()
    record = json.loads(captured.out)                  # stdout is the JSON only
    assert rc == 1 and "FAIL" in captured.err           # a PSNR of 1000 dB cannot be met
    assert (record["configurations"], record["done"], record["complete"]) == (1, 1, True)
    assert (record["observers"], record["eyes"]) == (1, 1)
    assert record["checks"]["passed"] is False and record["checks"]["cases"]
    assert all(not c["passed"] for c in record["checks"]["cases"])
    assert (out / "results.csv").is_file() and record["results"]["csv"] == str(out / "results.csv")
