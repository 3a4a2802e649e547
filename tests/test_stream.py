"""The steady view: frames of one view are fused, a changed view starts afresh."""

import numpy as np
import pytest

from fastvg.vision.stream import SteadyView, frame_difference, thumbnail


def _frame(seed: int, noise: float = 0.0, base: np.ndarray | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = rng.integers(0, 256, (48, 64, 3)).astype(np.float32) if base is None else base.astype(np.float32)
    return np.clip(f + rng.normal(0, noise, f.shape), 0, 255).astype(np.uint8)


def test_thumbnail_and_difference():
    f = _frame(0)
    t = thumbnail(f)
    assert t.shape == (32, 32) and t.dtype == np.float32 and 0 <= t.min() <= t.max() <= 1
    assert frame_difference(t, t) == 0.0
    assert frame_difference(thumbnail(np.zeros_like(f)), thumbnail(np.full_like(f, 255))) == pytest.approx(1.0)


def test_steady_frames_are_fused_and_a_new_view_starts_afresh():
    view = SteadyView(max_frames=3)
    a = _frame(0)
    e = np.eye(4, dtype=np.float32)
    assert np.allclose(view.add(a, e[0]), e[0])
    assert np.allclose(view.add(_frame(1, 2.0, a), e[1]), (e[0] + e[1]) / 2)  # sensor noise: same view
    assert np.allclose(view.add(_frame(2, 2.0, a), e[2]), (e[0] + e[1] + e[2]) / 3)
    assert np.allclose(view.add(_frame(3, 2.0, a), e[3]), (e[1] + e[2] + e[3]) / 3) and len(view) == 3
    b = _frame(9)  # another scene
    assert np.allclose(view.add(b, e[0]), e[0]) and len(view) == 1
    view.clear()
    assert len(view) == 0


def test_max_frames_one_is_the_frame_itself():
    view = SteadyView(max_frames=1)
    a = _frame(0)
    view.add(a, np.ones(3))
    assert np.allclose(view.add(a, np.array([0.0, 3.0, 0.0])), [0, 3, 0])
    with pytest.raises(ValueError):
        SteadyView(max_frames=0)
