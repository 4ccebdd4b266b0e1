"""Error messages that name what the user wrote: a value as it looks in YAML, and pydantic's validation
errors as one line per bad key."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import ValidationError

_PYDANTIC_WORDS = {
    "float_type": "expected a number",
    "int_type": "expected an integer",
    "finite_number": "expected a finite number",
    "string_type": "expected a text string",
    "list_type": "expected a list",
    "dict_type": "expected a mapping",
    "model_type": "expected a mapping",
    "missing": "missing key",
    "extra_forbidden": "unknown key",
}


def show(v: Any) -> str:
    """A value as the user wrote it: YAML words for booleans/null, plain digits for numbers."""
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return ".nan"
        return (".inf" if f > 0 else "-.inf") if math.isinf(f) else repr(f)
    if isinstance(v, str):
        return repr(v)
    return repr(v)[:60]


def pydantic_message(e: ValidationError) -> str:
    """``'camera.fx': expected a number, got true; ...`` for a pydantic error of a YAML mapping."""
    msgs = []
    for err in e.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        word = _PYDANTIC_WORDS.get(err["type"])
        if word is None:  # a model validator's own sentence
            msg = str(err["ctx"]["error"]) if "error" in err.get("ctx", {}) else err["msg"]
        elif err["type"] in ("missing", "extra_forbidden"):
            msg = word
        else:
            msg = f"{word}, got {show(err['input'])}"
        msgs.append(f"'{loc}': {msg}")
    return "; ".join(msgs)
