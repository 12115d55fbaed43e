"""The one C3D header reader on the c3d-corpus: agrees with the full reader, reads Intel, DEC and MIPS
files alike, and is what the upload limits and the worker's report rate use."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from mocaplabel.io import (
    C3D_DEC,
    C3D_INTEL,
    C3D_MIPS,
    parse_c3d_header,
    read_c3d,
    read_c3d_header,
)
from services.api.uploads import c3d_header_counts, c3d_processor
from tests.conftest import data_path


def corpus(name: str) -> Path:
    return data_path("c3d-corpus", name)


@pytest.mark.parametrize(
    "name",
    [
        "sample_02__pc_real.c3d",  # Intel, float
        "sample_02__dec_int.c3d",  # DEC, integer
        "sample_02__dec_real.c3d",  # DEC, float (word-swapped F-floats)
        "Vicon.c3d",
        "sample_26__Capture0002.c3d",  # first frame 244
        "sample_13__golfswing1.c3d",  # a rate that is not a whole number
    ],
)
def test_header_agrees_with_the_full_reader(name: str) -> None:
    path = corpus(name)
    header = read_c3d_header(path)
    trial = read_c3d(path)
    assert header is not None
    assert header.rate == pytest.approx(trial.rate, rel=1e-6)
    assert header.n_frames == trial.points.shape[0]
    assert header.n_points >= trial.points.shape[1]  # the reader drops model outputs, never adds


@pytest.mark.parametrize(
    "stem, kinds",
    [("sample_02__{}_int.c3d", ("pc", "dec", "sgi")), ("sample_02__{}_real.c3d", ("pc", "dec", "sgi")),
     ("sample_01__Eb015{}i.c3d", ("p", "v", "s")), ("sample_01__Eb015{}r.c3d", ("p", "v", "s"))],
)
def test_same_header_from_intel_dec_and_mips_files(stem: str, kinds: tuple[str, str, str]) -> None:
    """The same capture written by three processors: only the processor byte may differ."""
    headers = [read_c3d_header(corpus(stem.format(k))) for k in kinds]
    assert [h.processor for h in headers] == [C3D_INTEL, C3D_DEC, C3D_MIPS]
    intel = headers[0]
    for other in headers[1:]:
        assert replace(other, processor=C3D_INTEL, scale=intel.scale) == intel
        assert other.scale == pytest.approx(intel.scale, rel=1e-6)
    assert intel.rate > 0 and intel.n_frames > 0


def test_every_corpus_file_has_a_readable_header() -> None:
    files = sorted(p for p in corpus("").iterdir() if p.suffix.lower() == ".c3d")
    assert len(files) > 80
    for path in files:
        header = read_c3d_header(path)
        assert header is not None, path.name
        assert header.processor in (C3D_INTEL, C3D_DEC, C3D_MIPS), path.name
        assert header.rate > 0, path.name
        assert header.data_block > header.parameter_block, path.name


def test_not_a_c3d_header() -> None:
    assert parse_c3d_header(b"\x02\x50") is None  # too short
    head = bytearray(corpus("Vicon.c3d").read_bytes()[:1024])
    head[1] = 0x51
    assert parse_c3d_header(bytes(head)) is None


def test_upload_limits_use_the_same_reader() -> None:
    for name in ("sample_02__sgi_real.c3d", "sample_02__dec_real.c3d", "sample_26__Capture0002.c3d"):
        path = corpus(name)
        data = path.read_bytes()
        header = read_c3d_header(path)
        assert c3d_header_counts(data[:4096]) == (header.n_points, header.n_frames)
        assert c3d_processor(path) == header.processor
        assert header.rate > 0
    # a DEC file's rate is a DEC float: read as IEEE it would not be 50 Hz
    assert read_c3d_header(corpus("sample_02__dec_real.c3d")).rate == 50.0
