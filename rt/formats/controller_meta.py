"""A controller file's entries in a log's run metadata (the MCAP metadata record)."""

from __future__ import annotations

import json
import math

from hilrt.rt.formats.ssfile import ControllerFile


def controller_metadata(cf: ControllerFile | None) -> dict[str, str]:
    """The controller's design margins and any requirement it was shipped without, as the
    log's run metadata (strict JSON texts, so any reader parses them: a non-finite margin,
    e.g. an unlimited latency tolerance, is the string "inf"; empty without margins)."""

    def strict(v):
        if isinstance(v, dict):
            return {k: strict(x) for k, x in v.items()}
        if isinstance(v, list):
            return [strict(x) for x in v]
        return str(v) if isinstance(v, float) and not math.isfinite(v) else v

    prov = cf.provenance if cf is not None else {}
    out = {}
    if isinstance(prov.get("margins"), dict):
        out["controller_margins"] = json.dumps(
            strict(prov["margins"]), sort_keys=True, allow_nan=False
        )
    if prov.get("requirements_overridden"):
        out["controller_requirements_failed"] = json.dumps(prov["requirements_overridden"])
    return out
