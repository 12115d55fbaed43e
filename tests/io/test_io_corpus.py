"""Robustness: every file of c3d-corpus gives a Trial or one TrialFormatError, and this process lives.

The expected failures are pinned by name so that a reader change that starts refusing good files, or
accepting broken ones, shows up here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocaplabel.errors import TrialFormatError
from mocaplabel.io import read_trial
from mocaplabel.trial import Trial
from tests.conftest import data_path

# file -> what its error must say (ezc3d 1.7: SGI/MIPS unsupported, malformed parameters, no markers)
EXPECTED_FAILURES = {
    "sample_01__Eb015si.c3d": "MIPS",
    "sample_01__Eb015sr.c3d": "MIPS",
    "sample_02__sgi_int.c3d": "MIPS",
    "sample_02__sgi_real.c3d": "MIPS",
    "sample_06__MACsample.c3d": "MIPS",
    "sample_13__Dance.c3d": "OFFSET parameter is not an INT",
    "sample_13__golfswing.c3d": "OFFSET parameter is not an INT",
    "sample_16__basketball.c3d": "no valid sample",
    "sample_16__giant.c3d": "no valid sample",
    "sample_16__golf.c3d": "no valid sample",
    # ezc3d would allocate 12.6 GB on these two (sample_18 then segfaults when read leniently)
    "sample_18__bad_parameter_section.c3d": "bad_alloc",
    "sample_22__BKINtechnologies.c3d": "bad_alloc",
    "sample_20__phasespace_sample.c3d": "no 3D point channels",
    "sample_29__Facial-Sing.c3d": "not standard",
    "sample_30__emgwl.c3d": "no 3D point channels",
    "sample_35__Mega_Electronics_Isokinetic_EMG_Angle_Torque_Sample_File.c3d": "no 3D point channels",
}


def test_whole_corpus_reads_or_fails_cleanly() -> None:
    folder = data_path("c3d-corpus")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".c3d")
    assert len(files) >= 80
    failed: dict[str, str] = {}
    for path in files:
        try:
            tr = read_trial(path, timeout=60)
        except TrialFormatError as exc:
            msg = str(exc)
            assert msg.startswith(str(path)) and "\n" not in msg, msg
            failed[path.name] = msg
            continue
        assert isinstance(tr, Trial) and tr.n_frames > 0 and len(tr.labels) > 0
        assert tr.rate > 0 and tr.vertical_axis in (0, 1, 2)
        assert np.isfinite(tr.points).any(), path.name
        assert tr.meta["vertical_source"] in ("file", "estimated")
    assert set(failed) == set(EXPECTED_FAILURES), set(failed) ^ set(EXPECTED_FAILURES)
    for name, fragment in EXPECTED_FAILURES.items():
        assert fragment in failed[name], failed[name]


def test_a_non_c3d_file(tmp_path: Path) -> None:
    bad = tmp_path / "notes.c3d"
    bad.write_text("hello, this is not motion capture\n")
    with pytest.raises(TrialFormatError, match=r"notes\.c3d: is neither a C3D file .* nor a TRC file"):
        read_trial(bad)


def test_an_empty_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.c3d"
    empty.touch()
    with pytest.raises(TrialFormatError, match=r"empty\.c3d: is empty"):
        read_trial(empty)


def test_a_missing_file_and_a_folder(tmp_path: Path) -> None:
    with pytest.raises(TrialFormatError, match="no such file"):
        read_trial(tmp_path / "absent.c3d")
    with pytest.raises(TrialFormatError, match="is a directory"):
        read_trial(tmp_path)


@pytest.mark.parametrize("keep", [0.0005, 0.005, 0.5, 0.99997])
def test_truncated_c3d(tmp_path: Path, keep: float) -> None:
    src = data_path("gait-walknorm", "walkNorm_NP1001a16.c3d").read_bytes()
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(src[: int(len(src) * keep)])
    with pytest.raises(TrialFormatError, match=r"cut\.c3d: .*truncated"):
        read_trial(cut)


def test_c3d_magic_with_garbage_after_it(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    junk = bytearray(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    junk[0], junk[1] = 2, 0x50
    bad = tmp_path / "junk.bin"
    bad.write_bytes(bytes(junk))
    with pytest.raises(TrialFormatError, match=r"junk\.bin: "):
        read_trial(bad)


def test_c3d_content_is_recognised_whatever_the_name(tmp_path: Path) -> None:
    disguised = tmp_path / "trial.trc"
    disguised.write_bytes(data_path("c3d-corpus", "sample_02__pc_real.c3d").read_bytes())
    tr = read_trial(disguised)
    assert tr.meta["format"] == "c3d" and tr.points.shape == (89, 36, 3)
