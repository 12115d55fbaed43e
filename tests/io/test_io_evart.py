"""``sample_11__evart.c3d`` (c3d.org corpus, EVaRT) reads and now also writes: its ANALOG:RATE (1000 Hz)
disagrees with the samples it stores (16 per 60 Hz frame), which ezc3d's writer refused."""

from __future__ import annotations

from pathlib import Path

import ezc3d
import numpy as np

from mocaplabel.io import read_trial, write_labelled_c3d
from tests.conftest import data_path


def test_evart_sample_round_trips(tmp_path: Path) -> None:
    src = data_path("c3d-corpus", "sample_11__evart.c3d")
    tr = read_trial(src)
    names = [n for n in tr.labels if not n.startswith("*")][:5]
    assert len(names) == 5
    lab = np.stack([tr.channel(n) for n in names], axis=1)
    ext = np.stack([tr.channel(n) for n in tr.labels[5:8]], axis=1)
    out = write_labelled_c3d(tmp_path / "evart.labelled.c3d", marker_names=[f"L{n}" for n in names],
                             labelled=lab, extra=ext, rate=tr.rate, source=src)  # fmt: skip
    back = read_trial(out)
    assert back.n_frames == tr.n_frames == 243 and back.rate == tr.rate == 60.0
    for n in names:
        np.testing.assert_allclose(back.channel(f"L{n}"), tr.channel(n), atol=1e-3, equal_nan=True)
    before, after = ezc3d.c3d(str(src)), ezc3d.c3d(str(out))
    # C3D stores float32: denormal source values (channel 24 holds ~1e-323) read back as 0
    tiny = float(np.finfo(np.float32).tiny)
    # the source lists 24 SCALEs for 28 channels: ezc3d reads the last 4 with whatever memory follows the
    # list (denormals here, -0.0146 in another process), so only the 24 defined channels are compared, and
    # the written file defines all 28 (scale 1) so that it reads the same in every process
    n_scaled = len(before["parameters"]["ANALOG"]["SCALE"]["value"])
    assert n_scaled == 24 and after["data"]["analogs"].shape == before["data"]["analogs"].shape
    defined = np.s_[:, :n_scaled]
    np.testing.assert_allclose(after["data"]["analogs"][defined], before["data"]["analogs"][defined],
                               rtol=1e-6, atol=tiny)  # fmt: skip
    scale = np.ravel(after["parameters"]["ANALOG"]["SCALE"]["value"])
    assert scale.shape == (28,) and (scale[n_scaled:] == 1.0).all()
    assert np.ravel(after["parameters"]["ANALOG"]["OFFSET"]["value"]).shape == (28,)
    again = ezc3d.c3d(str(out))["data"]["analogs"]
    np.testing.assert_array_equal(again, after["data"]["analogs"])
    assert float(after["parameters"]["ANALOG"]["RATE"]["value"][0]) == 960.0  # 16 samples x 60 Hz
