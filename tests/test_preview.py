"""`chat --preview`: a real Tk window on a virtual X display shows the frame and the best guess."""

import os
import shutil
import subprocess
import time

import pytest

from conftest import generated_path
from fastvg import Agent
from fastvg.errors import FastvgError
from fastvg.vision.frames import StillImage


@pytest.fixture()
def display():
    if not shutil.which("Xvfb"):
        pytest.skip("Xvfb is not installed (scripts/setup.d/xvfb.sh installs it)")
    proc = subprocess.Popen(
        ["Xvfb", ":87", "-screen", "0", "640x480x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.0)
    old = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = ":87"
    yield ":87"
    proc.kill()
    proc.wait()
    if old is None:
        os.environ.pop("DISPLAY", None)
    else:
        os.environ["DISPLAY"] = old


def test_preview_shows_best_guess(display, tmp_path):
    from fastvg.interfaces.preview import PreviewWindow

    with Agent.open(tmp_path / "m") as agent:
        for lbl in ("apple", "laptop"):
            for i in range(5):
                agent.learn(lbl, StillImage(generated_path(lbl, i)).read())
        window = PreviewWindow(StillImage(generated_path("laptop", 12)), agent)
        window.start()
        deadline = time.time() + 30
        while time.time() < deadline and window.frames_drawn < 2:
            time.sleep(0.1)
        window.close()
        assert not window._thread.is_alive()
        assert window.frames_drawn >= 2
        assert window.last_caption.startswith("laptop ")


def test_preview_without_display_is_a_clear_error(monkeypatch, tmp_path):
    from fastvg.interfaces.preview import PreviewWindow

    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(FastvgError, match="needs a display"):
        PreviewWindow(StillImage(generated_path("apple", 0)), agent=None)
