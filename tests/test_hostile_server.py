"""`fastvg serve` against crafted requests and clients that send only pixel bombs (issue 14's campaign).

The same functions as benchmarks/robustness.py, with a shorter bomb run: the
server's peak resident memory (VmHWM) stays under 1 GB while 8 clients send
7000 x 7000 PNGs (RGB, 16-bit, RGBA), a 7000 x 7000 JPEG, a progressive JPEG
and a 4096 x 4096 RGBA PNG over HTTP and in bursts of WebSocket frames.
SOTA images: José Miguel Cano Santín, CC BY 4.0.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness

pytestmark = pytest.mark.skipif(not robustness.server_available(), reason="the web server is not installed")


@pytest.fixture(scope="module")
def launcher(sota):
    return robustness.shared_fork_launcher()


def test_crafted_requests_are_refused_or_handled(launcher, tmp_path):
    fig = robustness.hostile_http(tmp_path / "m", launcher)
    assert fig.failures == []
    assert fig.tried >= 8 and fig.accepted >= 1 and fig.refused >= 6


def test_pixel_bombs_from_eight_clients_keep_the_server_under_a_gigabyte(launcher, tmp_path):
    fig = robustness.bomb_load(tmp_path / "m", launcher, clients=8, seconds=8)
    print(f"peak {fig.rss_peak_mb:.0f} MB (start {fig.rss_start_mb:.0f} MB), {fig.requests} answers: {fig.by_status}")
    assert fig.failures == []
    assert fig.requests > 8 and 0 < fig.rss_peak_mb < 1024
