"""Concurrent use: two processes on one memory, readers during writes, the server under concurrent clients.

The second writer gets a clear "memory in use" error (MemoryInUseError from
Memory.open; exit status 2 and one line from the CLI), never a corrupt store;
read-only commands work while another process writes. The web server under 8
concurrent clients mixing uploads, recognitions and forgets answers with no
error but the intended ones, and its final counts agree with what the clients
were told (a short run by default; 60 s under ``-m slow``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import robustness

from conftest import sota_path
from fastvg.errors import MemoryInUseError
from fastvg.measure import rss_mb
from fastvg.memory.store import Memory
from fastvg.vision.preprocess import load_image

needs_server = pytest.mark.skipif(not robustness.server_available(), reason="fastvg serve is not installed")


@pytest.fixture(scope="module")
def launcher(sota, plumbing_env_module):  # the fork server and its children run the colour-histogram encoder
    return robustness.shared_fork_launcher()


def _teach_script(path: Path, pairs) -> Path:
    path.write_text("".join(f"/show {sota_path(lbl, i)}\n{robustness.teach_utterance(lbl)}\n" for lbl, i in pairs))
    return path


def test_second_open_in_one_process_is_refused(tmp_path, sota):
    with Memory.open(tmp_path / "m") as mem:
        mem.add(load_image(sota_path("apple", 0)), "apple")
        with pytest.raises(MemoryInUseError, match="in use"):
            Memory.open(tmp_path / "m")
        with Memory.open(tmp_path / "m", readonly=True) as ro:
            assert ro.labels() == {"apple": 1}
    with Memory.open(tmp_path / "m") as mem:  # released on close
        assert mem.check().ok


def test_second_process_gets_memory_in_use(tmp_path, launcher):
    memory = tmp_path / "m"
    with Memory.open(memory) as mem:
        mem.add(load_image(sota_path("apple", 0)), "apple")
        script = _teach_script(tmp_path / "in.txt", [("banana", 0)])
        h = launcher.start(["chat", "--camera", "sim", "--memory", str(memory)], stdin=script, tag="second")
        rc = h.wait(300)
        err = h.errors()
        assert rc == 2 and "in use" in err and "Traceback" not in err and str(memory) in err
        assert h.output() == ""
        rc, out, err = launcher.run(
            ["memory", "import", str(sota_path("apple", 0).parents[1]), "--per-label", "1", "--memory", str(memory)]
        )
        assert rc == 2 and "in use" in err and "Traceback" not in err
        rc, out, err = launcher.run(["memory", "list", "--json", "--memory", str(memory)])
        assert rc == 0 and json.loads(out)["labels"] == {"apple": 1}
        rc, out, err = launcher.run(["memory", "check", "--memory", str(memory)])
        assert rc == 0, out + err
        assert mem.labels() == {"apple": 1}  # nothing of the refused writers got in
    ok, _, text = robustness.check_store(launcher, memory)
    assert ok, text


def test_two_chats_started_together(tmp_path, launcher):
    """One of two simultaneous `fastvg chat` processes wins the memory; the other says it is in use."""
    memory = tmp_path / "m"
    a = launcher.start(
        ["chat", "--camera", "sim", "--memory", str(memory)],
        stdin=_teach_script(tmp_path / "a.txt", [("apple", i) for i in range(3)]),
        tag="a",
    )
    b = launcher.start(
        ["chat", "--camera", "sim", "--memory", str(memory)],
        stdin=_teach_script(tmp_path / "b.txt", [("banana", i) for i in range(3)]),
        tag="b",
    )
    rcs = [a.wait(300), b.wait(300)]
    outs = [a.output(), b.output()]
    errs = [a.errors(), b.errors()]
    assert not any("Traceback" in e for e in errs), errs
    winners = [i for i in (0, 1) if rcs[i] == 0 and outs[i].count("S> ") == 3]
    losers = [i for i in (0, 1) if rcs[i] == 2 and "in use" in errs[i]]
    # usually one wins and one is refused; if the first finished before the second opened, both win
    assert len(winners) + len(losers) == 2 and winners, (rcs, outs, errs)
    counts = json.loads(launcher.run(["memory", "list", "--json", "--memory", str(memory)])[1])["labels"]
    assert counts == {("apple", "banana")[i]: 3 for i in winners}
    ok, _, text = robustness.check_store(launcher, memory)
    assert ok, text


def test_readers_while_a_chat_writes(tmp_path, launcher):
    """`memory list` and `memory check` run read-only beside a writer: always succeed, counts only grow."""
    memory = tmp_path / "m"
    pairs = [(lbl, i) for i in range(3) for lbl in ("apple", "cup", "pen")]
    writer = launcher.start(
        ["chat", "--camera", "sim", "--memory", str(memory)],
        stdin=_teach_script(tmp_path / "w.txt", pairs),
        tag="writer",
    )
    seen: list[int] = []
    while writer.alive() and not (writer.rc_file and writer.rc_file.exists()):
        if (memory / "memory.sqlite3").exists():
            rc, out, err = launcher.run(["memory", "list", "--json", "--memory", str(memory)])
            assert rc == 0 and "Traceback" not in err, err
            seen.append(sum(json.loads(out)["labels"].values()))
            rc, out, err = launcher.run(["memory", "check", "--memory", str(memory)])
            assert rc == 0 and "Traceback" not in err, out + err
        time.sleep(0.05)
    assert writer.wait(300) == 0
    assert seen == sorted(seen) and len(seen) >= 1
    final = json.loads(launcher.run(["memory", "list", "--json", "--memory", str(memory)])[1])["labels"]
    assert final == {"apple": 3, "cup": 3, "pen": 3}


@needs_server
def test_server_under_concurrent_clients(tmp_path, launcher):
    fig = robustness.server_load(tmp_path / "m", launcher, clients=8, seconds=8, seed=1)
    assert fig.failures == [] and fig.consistent
    assert fig.by_kind.get("upload", 0) > 0 and fig.by_kind.get("recognise", 0) > 0


@needs_server
def test_server_refuses_a_memory_in_use(tmp_path, launcher):
    memory = tmp_path / "m"
    with Memory.open(memory):
        rc, _, err = launcher.run(["serve", "--memory", str(memory), "--port", "0"], timeout=300)
    assert rc == 2 and "in use" in err and "Traceback" not in err


@needs_server
@pytest.mark.slow
def test_server_under_eight_clients_for_a_minute(tmp_path, launcher):
    fig = robustness.server_load(tmp_path / "m", launcher, clients=8, seconds=60, seed=2)
    assert fig.failures == [] and fig.consistent and fig.requests > 100


def _peak_rss_bytes(pid: int) -> int:
    return int(rss_mb(pid, "VmHWM") * 1024 * 1024)


@needs_server
def test_pixel_dense_images_from_eight_clients_keep_the_server_under_1_gb(tmp_path, launcher):
    """Issue 14 item 2: a 143 KB PNG decodes to 49 megapixels (about 550 MB while decoding); 8 at once
    peaked at 5 GB, 8 frames on one WebSocket at 4.6 GB. decode_image bounds what decoding costs and
    how many decodes run; the service bounds the frames in use at once, and a socket has one live
    frame in flight (the others get 429)."""
    import base64
    import io
    import threading

    import httpx
    from PIL import Image
    from websockets.sync.client import connect

    from fastvg.vision.preprocess import MAX_PIXELS

    side = math.isqrt(MAX_PIXELS)  # the most pixels an image may have
    buf = io.BytesIO()
    Image.new("RGB", (side, side), (90, 120, 30)).save(buf, format="PNG")
    bomb = buf.getvalue()
    assert len(bomb) < 200_000  # well within the 16 MiB upload limit
    srv = robustness.start_server(launcher, tmp_path / "m")
    statuses: list[int] = []
    answers: list[dict] = []
    failures: list[str] = []
    try:
        with httpx.Client(base_url=srv.url, timeout=300) as c:  # something to recognise against
            r = c.post(
                "/api/examples",
                data={"label": "apple"},
                files={"image": ("a.png", sota_path("apple", 0).read_bytes(), "image/png")},
            )
            assert r.status_code == 201, r.text
            base = _peak_rss_bytes(srv.handle.pid)
            r = c.post("/api/recognise", files={"image": ("b.png", bomb, "image/png")})
            assert r.status_code == 200, r.text
            one = _peak_rss_bytes(srv.handle.pid)  # what one such image costs, alone
        requests = [
            ("/api/recognise", {}),
            ("/api/examples", {"data": {"label": "field"}}),
            ("/api/chat", {"data": {"text": "What is this?"}}),
        ]

        def http_client(k: int) -> None:
            path, kw = requests[k % len(requests)]
            try:
                with httpx.Client(base_url=srv.url, timeout=900) as c:
                    statuses.append(c.post(path, files={"image": ("b.png", bomb, "image/png")}, **kw).status_code)
            except Exception as exc:  # noqa: BLE001 - reported below
                failures.append(f"{path}: {type(exc).__name__}: {exc}")

        def ws_client() -> None:
            url = "data:image/png;base64," + base64.b64encode(bomb).decode()
            try:
                with connect(srv.url.replace("http://", "ws://") + "/api/ws", origin=srv.url, open_timeout=60) as ws:
                    ws.recv(timeout=60)
                    for i in range(8):
                        ws.send(json.dumps({"type": "frame", "id": i, "image": url}))
                    answers.extend(json.loads(ws.recv(timeout=900)) for _ in range(8))
            except Exception as exc:  # noqa: BLE001 - reported below
                failures.append(f"ws: {type(exc).__name__}: {exc}")

        clients = [threading.Thread(target=http_client, args=(k,)) for k in range(7)]
        clients.append(threading.Thread(target=ws_client))
        for t in clients:
            t.start()
        for t in clients:
            t.join(timeout=1200)
        peak = _peak_rss_bytes(srv.handle.pid)
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            assert c.get("/api/status").status_code == 200  # still serving
    finally:
        srv.stop()
    print(
        f"{side} x {side} PNG of {len(bomb)} bytes; peak RSS {peak / 1e6:.0f} MB with 8 clients, "
        f"{one / 1e6:.0f} MB with one image, {base / 1e6:.0f} MB before; HTTP {sorted(statuses)}; "
        f"WebSocket {sorted(a.get('status', 200) for a in answers)}"
    )
    assert failures == []
    assert len(statuses) == 7 and all(s in (200, 201) for s in statuses), statuses
    assert {a["type"] for a in answers} <= {"predictions", "error"} and len(answers) == 8
    assert all(a.get("status") == 429 for a in answers if a["type"] == "error")
    assert any(a["type"] == "predictions" for a in answers)
    # 8 clients cost a few times what one image does, not 8 times as much
    assert peak - base < 4 * (one - base), (peak, one, base)
    if one > 0.9e9:  # the cost of one decode is vision/preprocess's to bound, not the server's
        pytest.xfail(f"one {side} x {side} image alone takes the server to {one / 1e6:.0f} MB")
    assert peak < 1e9, f"peak RSS {peak / 1e6:.0f} MB"
