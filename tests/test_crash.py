"""Crash safety: `fastvg chat` taught through piped input and killed with SIGKILL at random moments.

After every kill `fastvg memory check` must pass and every example whose reply
was printed before the kill must be in the store (by label and image checksum).
The campaign itself lives in benchmarks/robustness.py, which prints the figures;
here it runs with fewer kills by default and with 50+ under ``-m slow``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness


@pytest.fixture(scope="module")
def launcher(sota, plumbing_env_module):  # the fork server and its children run the colour-histogram encoder
    return robustness.shared_fork_launcher()


def _assert_survived(fig: robustness.CrashFigures, kills: int) -> None:
    assert fig.failures == []
    assert fig.kills >= kills and fig.survived == fig.kills
    assert fig.checks_passed == fig.runs
    assert fig.lost == 0 and fig.extra == 0
    assert fig.acknowledged > 0
    assert fig.examples_in_store >= fig.acknowledged


def test_reply_parsing_matches_the_policy():
    from fastvg.dialogue.policy import _teach_reply

    for n in (1, 5, 6):
        assert robustness.stored_label_of(_teach_reply("desk_lamp", n, 5)) == "desk_lamp"
    assert robustness.stored_label_of("I don't know what this is. Please, tell me.") is None
    assert robustness.teach_utterance("apple") == "This is an apple."
    assert robustness.teach_utterance("desk_lamp") == "This is a desk lamp."


def test_chat_survives_random_kills(tmp_path, launcher):
    fig = robustness.crash_chat(tmp_path / "m", kills=8, launcher=launcher, seed=1, per_run=6)
    _assert_survived(fig, 8)


def test_real_fastvg_chat_process_survives_a_kill(tmp_path, sota):
    with robustness.SubprocessLauncher(tmp_path / "runs") as real:
        fig = robustness.crash_chat(tmp_path / "m", kills=1, launcher=real, seed=2, per_run=4, min_replies=1)
    _assert_survived(fig, 1)


def test_lost_example_is_detected():
    """The accounting itself: a printed reply whose example is missing counts as lost."""
    import collections

    fig = robustness.CrashFigures()
    before = collections.Counter({("apple", "a1"): 1})
    robustness._account(
        fig, before, [("apple", "a2")], ("pen", "p1"), collections.Counter({("apple", "a1"): 1, ("pen", "p1"): 1}), 1
    )
    assert fig.lost == 1 and fig.unacknowledged_kept == 1 and fig.extra == 0
    robustness._account(fig, before, [], None, collections.Counter({("apple", "a1"): 1, ("x", "y"): 1}), 2)
    assert fig.extra == 1


@pytest.mark.skipif(not robustness.server_available(), reason="fastvg serve is not installed")
def test_server_survives_random_kills_during_uploads(tmp_path, launcher):
    fig = robustness.crash_server(tmp_path / "m", kills=5, launcher=launcher, seed=5)
    _assert_survived(fig, 5)


@pytest.mark.slow
@pytest.mark.skipif(not robustness.server_available(), reason="fastvg serve is not installed")
def test_server_survives_fifty_kills_during_uploads(tmp_path, launcher):
    fig = robustness.crash_server(tmp_path / "m", kills=50, launcher=launcher, seed=6)
    _assert_survived(fig, 50)


@pytest.mark.slow
def test_chat_survives_fifty_kills(tmp_path, launcher):
    fig = robustness.crash_chat(tmp_path / "m", kills=50, launcher=launcher, seed=3)
    _assert_survived(fig, 50)


@pytest.mark.slow
def test_real_processes_survive_fifty_kills(tmp_path, sota):
    with robustness.SubprocessLauncher(tmp_path / "runs") as real:
        fig = robustness.crash_chat(tmp_path / "m", kills=50, launcher=real, seed=4, per_run=6)
    _assert_survived(fig, 50)
