"""JSON that is JSON: every number the project writes or prints is finite.

Python's ``json`` writes a non-finite float as ``NaN`` or ``Infinity``, which is not JSON (most
readers refuse it). :func:`json_text` writes such a value as ``null`` instead and, for a document
that is a mapping, says why under the key ``undefined``: the dotted path of each such value and
what it was (``{"ate_rmse_m": "not finite (nan)"}``), so an undefined metric is never mistaken
for a missing one.
"""

import json
import math
from typing import Any

UNDEFINED = "undefined"
"""The key of a document's mapping of dotted paths of its non-finite values to their reasons."""


def finite_values(value: Any, path: str = "") -> tuple[Any, dict[str, str]]:
    """``value`` with every non-finite float replaced by None (tuples become lists), and the
    dotted path of each replaced value mapped to ``"not finite (nan|inf|-inf)"``."""
    if isinstance(value, float) and not math.isfinite(value):
        return None, {path or "value": f"not finite ({value})"}
    if isinstance(value, dict):
        out, reasons = {}, {}
        for key, item in value.items():
            out[key], found = finite_values(item, f"{path}.{key}" if path else str(key))
            reasons.update(found)
        return out, reasons
    if isinstance(value, (list, tuple)):
        out, reasons = [], {}
        for i, item in enumerate(value):
            clean, found = finite_values(item, f"{path}[{i}]")
            out.append(clean)
            reasons.update(found)
        return out, reasons
    return value, {}


def json_text(value: Any, indent: int | None = 2) -> str:
    """JSON text of ``value`` (numbers, strings, None, lists, tuples, dicts) with a trailing
    newline; non-finite floats are null, and listed under ``UNDEFINED`` when ``value`` is a dict."""
    clean, reasons = finite_values(value)
    if reasons and isinstance(clean, dict):
        clean[UNDEFINED] = {**clean.get(UNDEFINED, {}), **reasons}
    return json.dumps(clean, indent=indent, allow_nan=False) + "\n"
