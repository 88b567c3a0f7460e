"""Results on disk are reused only when intact: a damaged result file reads as a clear error."""

import numpy as np
import pytest

from toolkit.errors import UnderclothError
from toolkit.fit.frame import FrameFit


def test_damaged_frame_fit_is_a_clear_error(tmp_path):
    rng = np.random.default_rng(0)
    fit = FrameFit(pose=rng.normal(size=(24, 3)), trans=np.zeros(3), beta=np.zeros(10),
                   T_Est=rng.normal(size=(50, 3)), vertices=rng.normal(size=(50, 3)), faces=np.zeros((4, 3), int),
                   energies={"total": 1.0}, iterations=3, timings={"fit": 0.5})
    path = tmp_path / "fit.npz"
    fit.save(path, ply=False)
    blob = path.read_bytes()
    for cut in range(0, len(blob), max(1, len(blob) // 40)):
        path.write_bytes(blob[:cut])
        with pytest.raises(UnderclothError, match="fit.npz: cannot read frame fit"):
            FrameFit.load(path)
    damaged = bytearray(blob)
    damaged[len(blob) // 3: len(blob) // 3 + 20] = bytes(20)
    path.write_bytes(bytes(damaged))
    with pytest.raises(UnderclothError, match="fit.npz"):
        FrameFit.load(path)
