"""TRC reading on the OpenSim/Cortex-style files of motions-expert1 and running."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocaplabel.errors import TrialFormatError
from mocaplabel.io import read_trc, read_trial
from tests.conftest import data_path

WALK1 = ("motions-expert1", "walking1.trc")


def _cells(path: Path, row: int) -> list[str]:
    """Raw cells of the row-th frame line (0-based) of a TRC file."""
    lines = [ln for ln in path.read_text().splitlines()[5:] if ln.strip()]
    return lines[row].split("\t")


def test_walking1() -> None:
    path = data_path(*WALK1)
    tr = read_trial(path)
    assert tr.points.shape == (143, 51, 3)
    assert tr.rate == 100.0 and tr.units == "mm"
    assert tr.vertical_axis == 1 and tr.meta["vertical_source"] == "convention"
    assert tr.meta["vertical_estimate"] == 1  # the data agrees with the convention
    assert tr.meta["format"] == "trc" and tr.source == str(path)
    assert tr.labels[:3] == ("r_knee", "r_shank_antsup", "r_ankle") and "r.ASIS" in tr.labels
    assert tr.labels[-1] == "L_HJC_reg"
    cells = _cells(path, 0)
    np.testing.assert_array_equal(tr.points[0, 0], [float(c) for c in cells[2:5]])
    j = tr.labels.index("L.PSIS")
    np.testing.assert_array_equal(tr.points[0, j], [float(c) for c in cells[2 + 3 * j : 5 + 3 * j]])
    assert 800 < np.median(tr.channel("r.ASIS")[:, 1]) < 1000  # pelvis height on Y
    assert np.isfinite(tr.points).all()


def test_running_trc_without_a_blank_line() -> None:
    tr = read_trial(data_path("running", "run0350cms.trc"))
    assert tr.points.shape == (836, 53, 3) and tr.rate == 250.0
    assert tr.labels[:2] == ("C7", "RSH") and tr.labels[-1] == "x53"
    np.testing.assert_allclose(tr.points[0, 0], [-5478.690918, 1588.100952, 209.901779])


def _variant(tmp_path: Path, name: str, edit) -> Path:
    text = data_path(*WALK1).read_text()
    out = tmp_path / name
    out.write_text(edit(text.splitlines()))
    return out


def test_empty_cells_are_gaps(tmp_path: Path) -> None:
    def blank(lines: list[str]) -> str:
        i = next(i for i, ln in enumerate(lines) if ln.split("\t")[0] == "2")  # frame 2
        cells = lines[i].split("\t")
        cells[2:5] = ["", "", ""]  # r_knee
        lines[i] = "\t".join(cells)
        return "\n".join(lines)

    tr = read_trc(_variant(tmp_path, "gap.trc", blank))
    assert np.isnan(tr.points[1, 0]).all()
    assert np.isfinite(tr.points[0, 0]).all() and np.isfinite(tr.points[1, 1:]).all()


def test_metres_are_converted_to_mm(tmp_path: Path) -> None:
    mm = read_trc(data_path(*WALK1))

    def to_metres(lines: list[str]) -> str:
        head = lines[2].split("\t")
        head[4] = "m"
        lines[2] = "\t".join(head)
        for i in range(5, len(lines)):
            cells = lines[i].split("\t")
            if len(cells) > 2:
                lines[i] = "\t".join(
                    cells[:2] + [f"{float(c) / 1000:.8f}" if c.strip() else c for c in cells[2:]]
                )
        return "\n".join(lines)

    m = read_trc(_variant(tmp_path, "metres.trc", to_metres))
    assert m.units == "m"
    np.testing.assert_allclose(m.points, mm.points, atol=1e-4)


def test_trc_content_is_recognised_whatever_the_name(tmp_path: Path) -> None:
    disguised = tmp_path / "really_a_trc.c3d"
    disguised.write_bytes(data_path(*WALK1).read_bytes())
    assert read_trial(disguised).points.shape == (143, 51, 3)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda lines: "\n".join(lines[:3]), "truncated"),
        (lambda lines: "\n".join(lines[:5]), "no frames"),
        (lambda lines: "\n".join([*lines[:7], lines[7].replace("\t", "\tabc", 3)]), r"line 8 .*not a number"),
        (lambda lines: "\n".join([*lines[:2], lines[2].replace("mm", "furlong"), *lines[3:]]), "furlong"),
        (lambda lines: "\n".join([*lines[:2], lines[2].replace("100.0", "0", 2), *lines[3:]]), "DataRate"),
    ],
)
def test_malformed_trc_is_one_readable_error(tmp_path: Path, edit, message: str) -> None:
    bad = _variant(tmp_path, "bad.trc", edit)
    with pytest.raises(TrialFormatError, match=message) as err:
        read_trial(bad)
    assert str(err.value).startswith(str(bad)) and "\n" not in str(err.value)
