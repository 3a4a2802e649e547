"""The progress helper: a bar whose total follows a time budget, so its ETA never runs past the budget."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fastvg.progress import bar, follow_budget


def _bar(total: int) -> SimpleNamespace:
    return SimpleNamespace(total=total, refresh=lambda: None)


def test_total_shrinks_to_the_steps_the_budget_allows():
    pb = _bar(1000)
    follow_budget(pb, done=10, elapsed_s=2.0, budget_s=20.0, most=1000)  # 5 steps/s for 20 s
    assert pb.total == 100
    follow_budget(pb, done=50, elapsed_s=5.0, budget_s=20.0, most=1000)  # faster now: 10 steps/s
    assert pb.total == 200


def test_total_stays_within_done_and_the_epoch_count():
    pb = _bar(100)
    follow_budget(pb, done=10, elapsed_s=0.1, budget_s=60.0, most=100)  # the epochs end first
    assert pb.total == 100
    follow_budget(pb, done=40, elapsed_s=70.0, budget_s=60.0, most=100)  # past the budget
    assert pb.total == 40
    follow_budget(pb, done=0, elapsed_s=0.0, budget_s=60.0, most=100)  # nothing to go by yet
    assert pb.total == 40


def test_a_real_disabled_bar_accepts_it(monkeypatch):
    monkeypatch.setenv("FASTVG_PROGRESS", "0")
    with bar(500, desc="x") as pb:
        follow_budget(pb, 5, 1.0, 10.0, 500)
        assert pb.total == 50


def test_conv4_training_bar_follows_its_budget(monkeypatch):
    from fastvg.vision import conv4

    seen: list[tuple[int, float, int]] = []
    real = conv4.follow_budget

    def spy(pb, done, elapsed, budget, most):
        seen.append((done, budget, most))
        real(pb, done, elapsed, budget, most)
        assert done <= pb.total <= most

    monkeypatch.setattr(conv4, "follow_budget", spy)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((16, 1, 28, 28)).astype(np.float32)
    y = np.repeat(np.arange(4), 4)
    conv4.train_conv4(x, y, channels=1, time_budget_s=30.0, max_epochs=2, batch_size=8)
    assert seen and seen[-1][0] == 4 and seen[-1][1:] == (30.0, 4)
