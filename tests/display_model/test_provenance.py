"""The render record and the dict round trips it is built from (TF control points, placement)."""

from __future__ import annotations

import json

import pytest

from lfsim.display_model import Placement
from lfsim.display_model.provenance import RenderRecord
from lfsim.errors import LfsimError
from lfsim.renderer.tf.transfer_function import TransferFunction


@pytest.mark.parametrize("name", TransferFunction.presets())
def test_every_preset_round_trips_through_json(name):
    tf = TransferFunction.preset(name)
    back = TransferFunction.from_dict(json.loads(json.dumps(tf.to_dict())))
    assert back == tf and back.same_function(tf)


def test_same_function_ignores_names_not_control_points():
    tf = TransferFunction.preset("ct_bone")
    renamed = TransferFunction.from_dict({**tf.to_dict(), "name": "mine", "description": "x"})
    assert renamed.same_function(tf) and renamed != tf
    moved = TransferFunction.from_dict({**tf.to_dict(), "value_range": [0.0, 2.0]})
    assert not moved.same_function(tf)


def test_placement_round_trip_and_errors():
    p = Placement((0.1, -0.2, 0.05), (10.0, 20.0, 30.0), 0.37)
    assert Placement.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    with pytest.raises(LfsimError, match="here: rotation_deg is missing"):
        Placement.from_dict({"position": [0, 0, 0]}, "here")
    with pytest.raises(LfsimError, match="placement: scale=.big. must be a finite number"):
        Placement.from_dict({"position": [0, 0, 0], "rotation_deg": [0, 0, 0], "scale": "big"})


def test_record_json_errors_name_the_source():
    with pytest.raises(LfsimError, match="f.exr: .*store must hold"):
        RenderRecord.from_json(json.dumps({"lfsim_version": "1", "store": {"path": 3},
                                           "placement": {}, "transfer_function": {},
                                           "renderer": {}}), "f.exr")
    good = {"lfsim_version": "1", "store": {"path": "s", "content_digest": "d"},
            "placement": Placement().to_dict(),
            "transfer_function": TransferFunction.preset("ct_bone").to_dict(),
            "renderer": {"working_set": {"no_such_setting": 1}}}
    rec = RenderRecord.from_json(json.dumps(good), "f.exr")
    with pytest.raises(LfsimError, match="working_set"):
        rec.working_set()
    bad_tf = {**good, "transfer_function": {"color": [[0, 1, 1, 1]]}}
    with pytest.raises(LfsimError, match="transfer_function.*extinction"):
        RenderRecord.from_json(json.dumps(bad_tf), "f.exr")
