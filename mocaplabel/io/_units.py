"""Length units of C3D/TRC files to millimetres.

Kept free of any import so that the ezc3d child, which loads nothing of mocaplabel, can load this file by
path and apply the same table as the parent.
"""

from __future__ import annotations

_EXACT = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
# Files in the wild truncate or spell out units: 'mete' (a 4-character field), 'meters', 'millimetres'.
_PREFIXES = (("millim", 1.0), ("centim", 10.0), ("met", 1000.0), ("inch", 25.4))


def mm_per_unit(unit: str) -> float | None:
    """Millimetres per one ``unit``, or None when the unit is not a length we know."""
    u = unit.strip().lower()
    if u in _EXACT:
        return _EXACT[u]
    for prefix, factor in _PREFIXES:
        if u.startswith(prefix):
            return factor
    return None
