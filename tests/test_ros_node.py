"""`fastvg ros` against a real ROS 1 master: SOTA frames on the image topic, utterances in, replies out.

Needs Debian's ROS 1 (`bash scripts/setup.d/ros.sh`, run by scripts/test.sh); skipped with the reason
otherwise. Run alone with `python -m pytest -m ros`. Everything listens on 127.0.0.1.
SOTA images: Cano Santín 2019, CC BY 4.0.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import xmlrpc.client
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO, sota_path

from fastvg.dialogue.policy import with_article
from fastvg.interfaces.ros_messages import depth_to_fields, rgb_to_fields
from fastvg.memory.store import Memory
from fastvg.vision.depth import DepthFilter
from fastvg.vision.preprocess import image_hash, load_image

pytestmark = [pytest.mark.ros, pytest.mark.filterwarnings("ignore::DeprecationWarning")]  # rospy's notifyAll()

SETUP_HINT = "run `bash scripts/setup.d/ros.sh` as root (Debian: ros-core python3-rospy python3-sensor-msgs)"
if shutil.which("rosmaster") is None:
    pytest.skip(f"ROS 1 is not installed (no rosmaster on PATH); {SETUP_HINT}", allow_module_level=True)
try:
    import rospy
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header, String
    from std_srvs.srv import Trigger
except ImportError as exc:
    pytest.skip(f"rospy is not importable from {sys.executable} ({exc}); {SETUP_HINT}", allow_module_level=True)

WAIT = 120.0  # seconds: a node's start includes loading torch and the encoder on a busy 2-core machine
DEPTH_TOPICS = [
    "--image-topic",
    "/kinect/rgb",
    "--depth-topic",
    "/kinect/depth",
    "--input-topic",
    "/dm/in",
    "--output-topic",
    "/dm/out",
    "--control-ns",
    "/fvg2",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen) -> int:
    """SIGTERM (not SIGINT: a background child may have it ignored), then SIGKILL after 15 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def wait_until(check: Callable[[], Any], what: str, timeout: float = WAIT, procs: tuple = ()) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        for proc, log in procs:
            if proc.poll() is not None:
                pytest.fail(f"the node exited ({proc.returncode}) while waiting for {what}:\n{log.read_text()}")
        time.sleep(0.05)
    logs = "\n".join(log.read_text()[-3000:] for _, log in procs)
    pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}\n{logs}")


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    """A rosmaster on a free loopback port; ROS_* set for this process and the nodes."""
    tmp = tmp_path_factory.mktemp("ros")
    env = {
        "ROS_MASTER_URI": f"http://127.0.0.1:{free_port()}",
        "ROS_IP": "127.0.0.1",
        "ROS_HOME": str(tmp / "ros_home"),
        "ROS_LOG_DIR": str(tmp / "ros_home" / "log"),
    }
    mp = pytest.MonkeyPatch()
    for key, value in env.items():
        mp.setenv(key, value)
    mp.delenv("ROS_HOSTNAME", raising=False)
    port = env["ROS_MASTER_URI"].rsplit(":", 1)[1]
    master_log = tmp / "master.log"
    with master_log.open("w") as out:
        master = subprocess.Popen(
            ["rosmaster", "--core", "-p", port],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ},
        )

    def up() -> bool:
        try:
            return xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).getPid("/probe")[0] == 1
        except OSError:
            return False

    wait_until(up, "the ROS master", timeout=20, procs=((master, master_log),))
    yield tmp
    stop(master)
    mp.undo()


@pytest.fixture(scope="module")
def nodes(ros_env, sota, plumbing_env_module):  # the nodes run the colour-histogram encoder
    """Two fastvg nodes started together: defaults (memory a/), and --depth-filter on remapped topics (memory b/)."""
    procs = []
    for name, extra in (("a", []), ("b", ["--depth-filter", *DEPTH_TOPICS])):
        log = ros_env / f"node_{name}.log"
        cmd = [
            sys.executable,
            "-m",
            "fastvg",
            "-v",
            "ros",
            "--memory",
            str(ros_env / name),
            "--rate",
            "10",
            "--save-dir",
            str(ros_env / f"snapshots_{name}"),
            "--node-name",
            f"fastvg_{name}",
            "--master-timeout",
            "20",
            *extra,
        ]
        with log.open("w") as out:
            procs.append(
                (
                    subprocess.Popen(
                        cmd,
                        stdout=out,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        env={**os.environ, "FASTVG_PROGRESS": "0"},
                        cwd=REPO,
                    ),
                    log,
                )
            )
    yield {"a": procs[0], "b": procs[1], "dir": ros_env}
    codes = [stop(p) for p, _ in procs]
    assert codes == [0, 0], "the nodes exit cleanly on SIGTERM:\n" + "\n".join(log.read_text() for _, log in procs)


class Client:
    """The test's side of the robot: publishers for camera, depth, utterances and commands; collected outputs."""

    def __init__(self, nodes, image: str, depth: str, said: str, replies: str, control: str) -> None:
        self.procs = (nodes["a"], nodes["b"])
        self.pubs = {
            "image": rospy.Publisher(image, Image, queue_size=1, latch=True),
            "depth": rospy.Publisher(depth, Image, queue_size=1, latch=True),
            "said": rospy.Publisher(said, String, queue_size=10),
            "learn": rospy.Publisher(f"{control}/learn", String, queue_size=10),
            "forget": rospy.Publisher(f"{control}/forget", String, queue_size=10),
        }
        self.replies: queue.Queue[str] = queue.Queue()
        self.reply_json: queue.Queue[dict] = queue.Queue()
        self.events: queue.Queue[dict] = queue.Queue()
        self.recognition: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.subs = [
            rospy.Subscriber(replies, String, lambda m: self.replies.put(m.data)),
            rospy.Subscriber(f"{control}/reply", String, lambda m: self.reply_json.put(json.loads(m.data))),
            rospy.Subscriber(f"{control}/events", String, lambda m: self.events.put(json.loads(m.data))),
            rospy.Subscriber(f"{control}/recognition", String, self._on_recognition),
        ]
        self.control = control
        self.n = 0
        needed = ["image", "said", "learn", "forget"] + (["depth"] if control == "/fvg2" else [])
        wait_until(
            lambda: (
                all(self.pubs[k].get_num_connections() > 0 for k in needed)
                and all(s.get_num_connections() > 0 for s in self.subs)
            ),
            f"the node under {control}",
            procs=self.procs,
        )

    def _on_recognition(self, msg: Any) -> None:
        with self._lock:
            self.recognition = json.loads(msg.data)

    def show(self, frame: np.ndarray, encoding: str = "rgb8", depth: np.ndarray | None = None) -> float:
        """Publish a frame with a fresh stamp; return once the node recognised that very frame."""
        self.n += 1
        stamp = 1000.0 + self.n
        if depth is not None:
            self.pubs["depth"].publish(Image(header=Header(stamp=rospy.Time.from_sec(stamp)), **depth_to_fields(depth)))
        header = Header(stamp=rospy.Time.from_sec(stamp), frame_id="camera_rgb_optical_frame")
        self.pubs["image"].publish(Image(header=header, **rgb_to_fields(frame, encoding)))

        def seen() -> bool:
            with self._lock:
                frame_info = self.recognition.get("frame") or {}
            return abs(frame_info.get("stamp", 0.0) - stamp) < 1e-6 and (
                depth is None or frame_info.get("depth_filtered") is True
            )

        wait_until(seen, f"the node to see frame {self.n}", procs=self.procs)
        return stamp

    def say(self, text: str) -> tuple[str, dict]:
        self.pubs["said"].publish(String(data=text))
        try:
            return self.replies.get(timeout=WAIT), self.reply_json.get(timeout=WAIT)
        except queue.Empty:
            pytest.fail(f"no reply to {text!r} within {WAIT:.0f} s")

    def command(self, name: str, label: str) -> dict:
        self.pubs[name].publish(String(data=label))
        try:
            return self.events.get(timeout=WAIT)
        except queue.Empty:
            pytest.fail(f"no event after {name} {label!r} within {WAIT:.0f} s")

    def call(self, service: str) -> Any:
        name = f"{self.control}/{service}"
        rospy.wait_for_service(name, timeout=WAIT)
        return rospy.ServiceProxy(name, Trigger)()

    def close(self) -> None:
        for p in self.pubs.values():
            p.unregister()
        for s in self.subs:
            s.unregister()


@pytest.fixture(scope="module")
def client_node(nodes):
    """This process as a ROS node (once per process: rospy cannot init twice), leaving logging as it found it."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    rospy.init_node("fastvg_test_client", anonymous=True, disable_signals=True, disable_rosout=True)
    for h in root.handlers[:]:  # rospy's logging config replaced the root handlers with a ROS log file
        if h not in handlers:
            root.removeHandler(h)
            h.close()
    for h in handlers:
        if h not in root.handlers:
            root.addHandler(h)
    root.setLevel(level)
    yield
    rospy.signal_shutdown("tests done")


def sota(label: str, i: int) -> np.ndarray:
    return load_image(sota_path(label, i))


def test_teach_two_labels_then_ask_about_untaught_frames(nodes, client_node) -> None:
    c = Client(
        nodes, "/camera/rgb/image_color", "/camera/depth/image_raw", "user_iter_topic", "/system_iter_topic", "/fastvg"
    )
    try:
        assert c.say("What is this?")[0] == "I can't see anything. Show me the object first."
        taught = []
        for label, encoding in (("apple", "rgb8"), ("banana", "bgr8")):
            for i in range(5):
                frame = sota(label, i)
                stamp = c.show(frame, encoding)
                text, payload = c.say(f"This is {with_article(label)}.")
                assert text == (f"I am learning {label}." if i == 4 else f"Please, show me more examples of {label}.")
                assert payload["frame"]["stamp"] == pytest.approx(stamp) and "store" in payload["actions"]
                taught.append(image_hash(frame))
            if label == "apple":  # learn / forget through the control topics, before the second label
                c.show(sota("cup", 0))
                event = c.command("learn", "cup")
                assert event["ok"] and event["count"] == 1 and event["text"] == "Please, show me more examples of cup."
                assert c.command("forget", "cup") == {
                    "action": "forget",
                    "ok": True,
                    "label": "cup",
                    "removed": 1,
                    "text": "Forgot cup (1 examples).",
                }
        for label, other, i in (("apple", "banana", 10), ("banana", "apple", 12)):  # frames never taught
            stamp = c.show(sota(label, i))
            text, payload = c.say("What is this?")
            x = with_article(label)
            assert text in (
                f"This is {x}. Am I right?",
                f"I think this is {x}. Am I right?",
                f"I am not sure. Is this {x}?",
            ), text  # two labels: the prior may only ask
            assert payload["label"] == label and payload["confidence"] >= 0.5
            assert payload["frame"]["stamp"] == pytest.approx(stamp)
            with c._lock:
                rec = dict(c.recognition)
            assert rec["label"] == label and rec["score"] >= 0.5
            assert [p["label"] for p in rec["predictions"]] == [label, other]
        assert c.say("yes")[0] in ("Great!", "I am updating my systems on banana.")

        status = json.loads(c.call("status").message)
        assert status["labels"] == {"apple": 5, "banana": 6} and sorted(status["learned"]) == ["apple", "banana"]
        saved = c.call("save")
        assert saved.success, saved.message
        manifest = json.loads((Path(json.loads(saved.message)["path"]) / "manifest.json").read_text())
        assert len(manifest["examples"]) == 11
        with Memory.open(nodes["dir"] / "a", readonly=True) as mem:  # the node decoded rgb8 and bgr8 exactly
            stored = [e.image_sha256 for e in mem.examples()]
        assert stored[:10] == taught
    finally:
        c.close()


def test_depth_filter_and_remapped_topics(nodes, client_node) -> None:
    c = Client(nodes, "/kinect/rgb", "/kinect/depth", "/dm/in", "/dm/out", "/fvg2")
    try:
        frame = sota("rubber_duck", 2)
        yy, xx = np.mgrid[0:112, 0:112]  # a half-resolution depth map: object at 0.85 m, the rest at 1.6 m
        depth = np.where((yy - 56) ** 2 + (xx - 56) ** 2 <= 30**2, 850, 1600).astype(np.uint16)
        c.show(frame, "rgb8", depth=depth)
        event = c.command("learn", "rubber duck")
        assert event["ok"] and event["label"] == "rubber_duck" and event["frame"]["depth_filtered"] is True
        assert c.say("What is this?")[0] == "I am not sure. Is this a rubber duck?"  # recognised from one example
        expected = DepthFilter().apply(frame, depth)
        assert (expected == 255).all(axis=2).mean() > 0.5  # most of the frame was painted white
        with Memory.open(nodes["dir"] / "b", readonly=True) as mem:
            (example,) = mem.examples()
            np.testing.assert_array_equal(mem.load_image(example), expected)
    finally:
        c.close()
