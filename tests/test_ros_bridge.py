"""The ROS node's logic without ROS: RobotBridge over a real agent, and `fastvg ros` on a machine without rospy.

SOTA images: Cano Santín 2019, CC BY 4.0.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from conftest import sota_path

from fastvg.agent import Agent
from fastvg.cli import main
from fastvg.interfaces.ros import RobotBridge, RosTopics, topics_from_args
from fastvg.memory.store import Memory
from fastvg.vision.depth import DepthFilter
from fastvg.vision.preprocess import image_hash, load_image

pytestmark = pytest.mark.ros


@pytest.fixture
def agent(tmp_path, plumbing_encoder, sota):
    with Agent.open(tmp_path / "memory", encoder=plumbing_encoder) as a:
        yield a


def show(bridge: RobotBridge, label: str, i: int) -> np.ndarray:
    frame = load_image(sota_path(label, i))
    bridge.on_image(frame, {"seq": i, "stamp": float(i), "frame_id": "camera_rgb_optical_frame"})
    return frame


def test_dialogue_through_the_bridge(agent) -> None:
    bridge = RobotBridge(agent)
    assert bridge.utterance("What is this?")[0] == "I can't see anything. Show me the object first."
    assert bridge.recognition() is None
    show(bridge, "cup", 0)
    assert json.loads(bridge.recognition())["label"] is None  # a frame, but nothing learned yet
    for label in ("apple", "banana"):
        for i in range(5):
            show(bridge, label, i)
            text, payload = bridge.utterance(f"This is a {label}.")
            expected = f"I am learning {label}." if i == 4 else f"Please, show me more examples of {label}."
            assert text == expected
            assert json.loads(payload)["frame"]["stamp"] == float(i)
    show(bridge, "banana", 12)
    text, payload = bridge.utterance("What is this?")
    assert text in (
        "This is a banana. Am I right?",
        "I think this is a banana. Am I right?",
        "I am not sure. Is this a banana?",
    )  # two labels: the prior may only ask
    assert json.loads(payload)["label"] == "banana"
    rec = json.loads(bridge.recognition())
    assert rec["label"] == "banana" and rec["score"] >= 0.5 and rec["frame"]["stamp"] == 12.0
    assert bridge.utterance("yes")[0] in ("Great!", "I am updating my systems on banana.")


def test_learn_forget_save_status(agent, tmp_path) -> None:
    bridge = RobotBridge(agent, save_dir=tmp_path / "snaps")
    assert bridge.learn("apple")["ok"] is False  # no frame yet
    for i in range(2):
        show(bridge, "cup", i)
        event = bridge.learn("Cup")
        assert event["ok"] and event["label"] == "cup" and event["count"] == i + 1
        assert event["text"] == "Please, show me more examples of cup."
    show(bridge, "book", 0)
    assert bridge.learn("book")["ok"]
    assert bridge.status() == {"labels": {"book": 1, "cup": 2}, "learned": [], "depth_filter": False}
    first, second = bridge.save(), bridge.save()
    assert first["ok"] and second["ok"] and first["path"] != second["path"] and first["examples"] == 3
    manifest = json.loads((tmp_path / "snaps" / first["path"].rsplit("/", 1)[1] / "manifest.json").read_text())
    assert sorted(e["label"] for e in manifest["examples"]) == ["book", "cup", "cup"]
    assert bridge.save(first["path"])["ok"] is False  # an export never overwrites
    assert bridge.forget("cup") == {
        "action": "forget",
        "ok": True,
        "label": "cup",
        "removed": 2,
        "text": "Forgot cup (2 examples).",
    }
    assert bridge.forget("cup")["ok"] is False
    assert bridge.forget("a/b")["ok"] is False
    assert bridge.status()["labels"] == {"book": 1}


def test_depth_filter_applies_to_stored_frames(agent) -> None:
    f = DepthFilter()
    bridge = RobotBridge(agent, depth_filter=f)
    frame = show(bridge, "apple", 0)
    assert bridge.current_frame()[1]["depth_filtered"] is False  # no depth yet: unfiltered, and it says so
    yy, xx = np.mgrid[0:224, 0:224]
    depth = np.where((yy - 112) ** 2 + (xx - 112) ** 2 < 70**2, 900, 2000).astype(np.uint16)
    bridge.on_depth(depth)
    filtered, info = bridge.current_frame()
    assert info["depth_filtered"] is True
    np.testing.assert_array_equal(filtered, f.apply(frame, depth))
    event = bridge.learn("apple")
    assert event["ok"] and event["frame"]["depth_filtered"] is True
    (example,) = agent.memory.examples("apple")
    assert example.image_sha256 == image_hash(f.apply(frame, depth)) != image_hash(frame)


def test_topic_defaults_are_the_thesis_names() -> None:
    t = RosTopics()
    assert (t.image, t.utterances, t.replies) == ("/camera/rgb/image_color", "user_iter_topic", "/system_iter_topic")
    assert (t.depth, t.recognition, t.command("learn")) == (
        "/camera/depth/image_raw",
        "/fastvg/recognition",
        "/fastvg/learn",
    )
    from fastvg.cli import build_parser

    args = build_parser().parse_args(["ros", "--image-topic", "/kinect/rgb", "--control-ns", "/robot/fvg/"])
    t = topics_from_args(args)
    assert t.image == "/kinect/rgb" and t.recognition == "/robot/fvg/recognition"
    assert args.depth_filter is False and args.depth_near == 0.7 and args.depth_far == 1.0


def test_without_rospy_the_command_says_how_to_install(monkeypatch, tmp_path, capsys) -> None:
    monkeypatch.setitem(sys.modules, "rospy", None)  # makes `import rospy` raise ImportError
    assert main(["ros", "--memory", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "rospy" in err and "scripts/setup.d/ros.sh" in err and "python3-rospy" in err
    assert not (tmp_path / "m").exists(), "nothing is opened before ROS is found"
    assert main(["ros", "--depth-filter", "--depth-near", "1.2", "--depth-far", "0.8"]) == 2
    assert "near < far" in capsys.readouterr().err


def test_memory_is_readable_while_the_bridge_holds_it(agent) -> None:
    bridge = RobotBridge(agent)
    show(bridge, "book", 2)
    assert bridge.learn("book")["ok"]
    with Memory.open(agent.memory.directory, readonly=True) as mem:
        assert mem.labels() == {"book": 1}
