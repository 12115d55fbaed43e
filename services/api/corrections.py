"""A clinician's corrections of a labelled trial: assign, swap or clear a marker's label over a frame range.

The labelled trial is a set of channels: one per model marker (``markers``, NaN where unlabelled), then the
points no marker took (``*0``, ``*1`` …). A correction only moves points between channels, never moves or
invents a point, so the corrected trial holds exactly the points that were captured:

- ``swap`` a, b: the two channels exchange their points over the frames (either may be a ``*k`` channel,
  so "this unlabelled point is LKNE" is a swap of LKNE with ``*k``);
- ``assign`` marker, source: the marker takes the source channel's point; what the marker had goes to the
  source when the source is a ``*k`` channel (an exchange), else to a new ``*k`` channel, and a source
  marker is left unlabelled;
- ``clear`` marker: its point goes to a new ``*k`` channel; the marker is unlabelled.

Corrections are replayed in order on the labelled trial, so the stored list is the whole truth and an undo
is a replay without the last one. A corrected sample has confidence 1 (a person decided it) and is marked
``manual``; a cleared one has confidence 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

Op = Literal["swap", "assign", "clear"]
OPS: tuple[str, ...] = ("swap", "assign", "clear")


class CorrectionError(ValueError):
    """A correction that does not fit the trial (unknown channel, frames out of range)."""


@dataclass(frozen=True)
class Correction:
    """One correction. frames: (first, last) frame indices, 0-based and inclusive."""

    op: Op
    marker: str
    frames: tuple[int, int]
    other: str | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Correction:
        frames = d.get("frames")
        first, last = int(frames[0]), int(frames[1])
        return cls(op=d["op"], marker=d["marker"], frames=(first, last), other=d.get("other"))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"op": self.op, "marker": self.marker, "frames": list(self.frames)}
        if self.other is not None:
            out["other"] = self.other
        return out


@dataclass
class LabelledState:
    """A labelled trial as channels. points: (T, n + k, 3) mm, the n markers first, then the k ``*`` channels;
    confidence, manual: (T, n)."""

    markers: list[str]
    points: np.ndarray
    confidence: np.ndarray
    manual: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    @property
    def channels(self) -> list[str]:
        return self.markers + [f"*{k}" for k in range(self.points.shape[1] - len(self.markers))]

    def copy(self) -> LabelledState:
        return LabelledState(
            list(self.markers), self.points.copy(), self.confidence.copy(), self.manual.copy()
        )

    def labelled(self) -> np.ndarray:
        """(T, n) True where the marker has a point."""
        return np.isfinite(self.points[:, : len(self.markers)]).all(axis=2)

    def _index(self, name: str | None, what: str, *, marker_only: bool = False) -> int:
        names = self.markers if marker_only else self.channels
        if name is None or name not in names:
            kind = "a marker of the model" if marker_only else "a marker or an unlabelled channel *k"
            raise CorrectionError(f"{what} {name!r} is not {kind} of this trial")
        return names.index(name)

    def _new_channel(self) -> int:
        pad = np.full((self.n_frames, 1, 3), np.nan)
        self.points = np.concatenate([self.points, pad], axis=1)
        return self.points.shape[1] - 1

    def _decided(self, rows: slice, channel: int) -> None:
        """A person has decided this marker's samples over ``rows``: confidence 1 where labelled, else 0."""
        if channel < len(self.markers):
            has = np.isfinite(self.points[rows, channel]).all(axis=1)
            self.confidence[rows, channel] = np.where(has, 1.0, 0.0)
            self.manual[rows, channel] = True

    def _move_out(self, rows: slice, channel: int) -> None:
        """Give the channel's points over ``rows`` to a new ``*k`` channel (none made when it has none)."""
        if np.isfinite(self.points[rows, channel]).any():
            k = self._new_channel()
            self.points[rows, k] = self.points[rows, channel]
        self.points[rows, channel] = np.nan

    def apply(self, c: Correction) -> None:
        """Apply one correction in place; CorrectionError when it does not fit."""
        if c.op not in OPS:
            raise CorrectionError(f"op {c.op!r} is not one of {', '.join(OPS)}")
        first, last = c.frames
        if not (0 <= first <= last < self.n_frames):
            raise CorrectionError(
                f"frames {first}..{last} are not a range inside the trial's frames 0..{self.n_frames - 1}"
            )
        rows = slice(first, last + 1)
        if c.op == "swap":
            a = self._index(c.marker, "marker")
            b = self._index(c.other, "other")
            if a == b:
                raise CorrectionError(f"cannot swap {c.marker!r} with itself")
            self.points[rows, [a, b]] = self.points[rows, [b, a]]
            self._decided(rows, a)
            self._decided(rows, b)
        elif c.op == "clear":
            m = self._index(c.marker, "marker", marker_only=True)
            self._move_out(rows, m)
            self._decided(rows, m)
        else:
            m = self._index(c.marker, "marker", marker_only=True)
            src = self._index(c.other, "source")
            if src == m:
                raise CorrectionError(f"{c.marker!r} already carries its own label")
            if src >= len(self.markers):  # an unlabelled channel: exchange, so no point is lost
                self.points[rows, [m, src]] = self.points[rows, [src, m]]
            else:
                self._move_out(rows, m)
                self.points[rows, m] = self.points[rows, src]
                self.points[rows, src] = np.nan
                self._decided(rows, src)
            self._decided(rows, m)


def replay(base: LabelledState, corrections: list[Correction]) -> LabelledState:
    """The state after ``corrections`` in order, from a copy of ``base``."""
    state = base.copy()
    for c in corrections:
        state.apply(c)
    return state
