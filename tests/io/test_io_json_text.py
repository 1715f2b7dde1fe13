"""JSON output: non-finite numbers are written as null, with the reason under 'undefined'."""

import json
import math

import pytest

from d2gslam_warp.io.json_text import UNDEFINED, json_text


def strict_load(text: str):
    """json.loads that refuses NaN and Infinity, as a strict JSON reader does."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_non_finite_values_become_null_with_their_paths():
    doc = {"ate_rmse_m": math.nan, "rows": [{"ms": 1.5}, {"ms": math.inf}], "pair": (2.0, -math.inf),
           "nested": {"ok": 3, "bad": math.nan}, "name": "nan"}
    back = strict_load(json_text(doc))
    assert back["ate_rmse_m"] is None and back["rows"] == [{"ms": 1.5}, {"ms": None}]
    assert back["pair"] == [2.0, None] and back["nested"] == {"ok": 3, "bad": None} and back["name"] == "nan"
    assert back[UNDEFINED] == {"ate_rmse_m": "not finite (nan)", "rows[1].ms": "not finite (inf)",
                               "pair[1]": "not finite (-inf)", "nested.bad": "not finite (nan)"}


def test_a_finite_document_is_written_as_is():
    doc = {"a": 1.25, "b": [1, 2], "c": None, "d": {"e": True}}
    text = json_text(doc)
    assert strict_load(text) == doc and UNDEFINED not in text and text.endswith("}\n")


@pytest.mark.parametrize("value, expected", [(math.nan, None), ([math.inf], [None]),
                                             ([[1.0, -math.inf]], [[1.0, None]])])
def test_a_document_that_is_not_a_mapping_has_nulls_only(value, expected):
    assert strict_load(json_text(value)) == expected
