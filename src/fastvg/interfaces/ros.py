"""`fastvg ros`: the agent as a ROS 1 node, a drop-in for the thesis's recogniser on a Kinect robot.

Topics (defaults = the thesis's where it had one)::

    in   /camera/rgb/image_color   sensor_msgs/Image   the camera (rgb8, bgr8, mono8, Bayer, ...)
    in   /camera/depth/image_raw   sensor_msgs/Image   depth (16UC1 mm / 32FC1 m), only with --depth-filter
    in   user_iter_topic           std_msgs/String     what the user says
    out  /system_iter_topic        std_msgs/String     what the agent answers
    out  /fastvg/reply             std_msgs/String     the same answer as JSON (intent, label, actions, frame)
    out  /fastvg/recognition       std_msgs/String     JSON {"label", "score", "predictions", "frame"}, --rate Hz
    in   /fastvg/learn             std_msgs/String     a label: store the current frame under it
    in   /fastvg/point             std_msgs/String     "X Y" (a pixel) or "X0 Y0 X1 Y1" (a box) of the camera
                                                       frame: what "this" is in the next utterance (10 s)
    in   /fastvg/forget            std_msgs/String     a label: forget all its examples
    in   /fastvg/save              std_msgs/String     a folder (or empty): export the memory there
    out  /fastvg/events            std_msgs/String     JSON result of each learn / forget / save
    srv  /fastvg/save, /fastvg/status, /fastvg/recognise   std_srvs/Trigger (when python3-std-srvs is installed)

Everything but :func:`run_node` is ROS-free (:class:`RobotBridge` holds the
node's logic and is tested without ROS); rospy is imported only when the node
starts, so `fastvg` works on machines without ROS.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fastvg.agent import Agent, Reply
from fastvg.config import Settings, default_memory_dir
from fastvg.dialogue.intents import needs_frame
from fastvg.errors import FastvgError
from fastvg.grounding import parse_pointing
from fastvg.interfaces.options import add_memory_option, add_model_options, add_stream_option
from fastvg.interfaces.ros_messages import (
    depth_to_array,
    header_info,
    image_to_rgb,
    recognition_json,
)
from fastvg.memory.labels import normalise_label
from fastvg.vision.depth import DEFAULT_FAR_M, DEFAULT_NEAR_M, DepthFilter

log = logging.getLogger(__name__)

#: Seconds a pointing gesture on /fastvg/point waits for the utterance it belongs to.
POINT_TTL = 10.0

ROS_INSTALL_HINT = (
    "ROS 1 (rospy) is not importable from this Python. On Debian/Ubuntu run `bash scripts/setup.d/ros.sh` "
    "from the fastvg source tree (as root): it installs ros-core python3-rospy python3-sensor-msgs "
    "python3-std-msgs python3-std-srvs and makes the venv see them. With another ROS install, source its "
    "setup.bash before running fastvg."
)


@dataclass(frozen=True)
class RosTopics:
    """Topic names of the node. Relative names (no leading /) resolve in the node's namespace, as in the thesis."""

    image: str = "/camera/rgb/image_color"
    depth: str = "/camera/depth/image_raw"
    utterances: str = "user_iter_topic"
    replies: str = "/system_iter_topic"
    control: str = "/fastvg"

    @property
    def recognition(self) -> str:
        """The current recognition, JSON."""
        return f"{self.control}/recognition"

    @property
    def reply_json(self) -> str:
        """Each reply as JSON."""
        return f"{self.control}/reply"

    def command(self, name: str) -> str:
        """The topic (and service) of one control command: learn, forget, save, events, status, recognise."""
        return f"{self.control}/{name}"


#: The thesis's own names, for the docs and for `fastvg ros --help`.
THESIS_TOPICS = {"image": "/camera/rgb/image_color", "utterances": "user_iter_topic", "replies": "/system_iter_topic"}


class RobotBridge:
    """What the node does, without ROS: keep the latest frame (and depth), answer, learn, forget, save, recognise.

    Callbacks of different topics run in different threads; the latest frame is
    swapped under a lock and the agent serialises its own mutations.
    """

    def __init__(
        self,
        agent: Agent,
        depth_filter: DepthFilter | None = None,
        save_dir: str | Path | None = None,
        max_depth_lag: float = 1.0,
    ) -> None:
        self.agent = agent
        self.depth_filter = depth_filter
        self.save_dir = Path(save_dir) if save_dir is not None else agent.memory.directory.parent / "snapshots"
        self.max_depth_lag = max_depth_lag
        self._lock = threading.Lock()  # guards the latest frame and depth map
        self._command_lock = threading.Lock()  # one memory-touching command at a time (callback threads)
        self._frame: np.ndarray | None = None
        self._frame_info: dict[str, Any] | None = None
        self._frame_time = 0.0
        self._depth: np.ndarray | None = None
        self._depth_time = 0.0
        self._warned: set[str] = set()
        self._pointing: tuple[dict[str, Any], float] | None = None  # the last gesture and when it came

    # ------------------------------------------------------------ input
    def on_image(self, frame: np.ndarray, info: dict[str, Any] | None = None) -> None:
        """A new camera frame (RGB uint8) and its header info."""
        with self._lock:
            self._frame, self._frame_info, self._frame_time = frame, dict(info or {}), time.monotonic()

    def on_depth(self, depth: np.ndarray) -> None:
        """A new depth map (uint16 mm or float32 m)."""
        with self._lock:
            self._depth, self._depth_time = depth, time.monotonic()

    def current_frame(self) -> tuple[np.ndarray | None, dict[str, Any] | None]:
        """The latest frame, depth-filtered when the filter is on and a recent depth map exists, with its info.

        info gains ``depth_filtered`` (bool) when the filter is on.
        """
        with self._lock:
            frame, info, t_frame = self._frame, self._frame_info, self._frame_time
            depth, t_depth = self._depth, self._depth_time
        if frame is None or self.depth_filter is None:
            return frame, info
        info = dict(info or {})
        if depth is None or abs(t_frame - t_depth) > self.max_depth_lag:
            self._warn_once("depth", "the depth filter is on but no recent depth map came; using unfiltered frames")
            info["depth_filtered"] = False
            return frame, info
        info["depth_filtered"] = True
        return self.depth_filter.apply(frame, depth), info

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(message)

    def on_point(self, text: str) -> dict[str, Any]:
        """A pointing gesture, "X Y" or "X0 Y0 X1 Y1" in pixels of the camera frame, for the next utterance.

        It is used by the next utterance that needs a frame within POINT_TTL seconds; an event dict.
        """
        try:
            point, box = parse_pointing(text)
        except FastvgError as exc:
            return {"action": "point", "ok": False, "text": str(exc)}
        gesture: dict[str, Any] = {"point": point} if point is not None else {"box": box}
        with self._lock:
            self._pointing = (gesture, time.monotonic())
        return {"action": "point", "ok": True, **{k: list(v) for k, v in gesture.items()}}

    def _take_pointing(self) -> dict[str, Any]:
        with self._lock:
            pointing, self._pointing = self._pointing, None
        if pointing is None or time.monotonic() - pointing[1] > POINT_TTL:
            return {}
        return pointing[0]

    # ------------------------------------------------------------ talking
    def utterance(self, text: str) -> tuple[str, str]:
        """Answer one utterance about the current frame: (reply text, reply JSON)."""
        frame, info = self.current_frame() if needs_frame(text) else (None, None)
        gesture = self._take_pointing() if frame is not None else {}
        try:
            with self._command_lock:
                # the topic is a live camera: a question reads its last frames (teaching stores this one)
                reply = self.agent.respond(text, frame, source=self._source(info), stream=self._source(info), **gesture)
        except FastvgError as exc:
            return str(exc), json.dumps({"text": str(exc), "error": type(exc).__name__, "frame": info})
        payload = reply.as_dict()
        payload["frame"] = info
        return reply.text, json.dumps(payload, ensure_ascii=False)

    def recognition(self) -> str | None:
        """The current frame's recognition as JSON, or None before the first frame."""
        frame, info = self.current_frame()
        if frame is None:
            return None
        try:
            preds = self.agent.recognise(frame, stream=self._source(info))
        except FastvgError as exc:
            self._warn_once("recognise", f"cannot recognise the camera's frames: {exc}")
            return None
        return recognition_json(preds, info)

    # ------------------------------------------------------------ control
    def learn(self, label: str) -> dict[str, Any]:
        """Store the current frame under label (retraining when it becomes learned); an event dict."""
        frame, info = self.current_frame()
        if frame is None:
            return {
                "action": "learn",
                "ok": False,
                "label": label,
                "frame": None,
                "text": "No camera frame has arrived yet; check the image topic.",
            }
        try:
            with self._command_lock:
                reply: Reply = self.agent.learn(label, frame, source=self._source(info))
                count = self.agent.memory.count(reply.label) if reply.label else 0
        except FastvgError as exc:
            return {"action": "learn", "ok": False, "label": label, "text": str(exc), "frame": info}
        return {
            "action": "learn",
            "ok": "store" in reply.actions,
            "label": reply.label,
            "text": reply.text,
            "count": count,
            "actions": list(reply.actions),
            "frame": info,
        }

    def forget(self, label: str) -> dict[str, Any]:
        """Forget every example of label; an event dict."""
        try:
            name = normalise_label(label)
            with self._command_lock:
                n = self.agent.forget(name)
        except FastvgError as exc:
            return {"action": "forget", "ok": False, "label": label, "text": str(exc)}
        return {
            "action": "forget",
            "ok": n > 0,
            "label": name,
            "removed": n,
            "text": f"Forgot {name} ({n} examples)." if n else f"There is no label {name!r}.",
        }

    def save(self, folder: str | None = None) -> dict[str, Any]:
        """Export the memory as an ImageFolder tree (+ manifest.json) to folder, or a new snapshot of save_dir."""
        out = Path(folder).expanduser() if folder else self.save_dir / time.strftime("%Y%m%d-%H%M%S")
        if not folder:
            stem, i = out, 1
            while out.exists():
                out, i = stem.with_name(f"{stem.name}-{i}"), i + 1
        try:
            with self._command_lock:
                n = self.agent.memory.export_folder(out)
        except (FastvgError, OSError) as exc:
            return {"action": "save", "ok": False, "path": str(out), "text": str(exc)}
        return {"action": "save", "ok": True, "path": str(out), "examples": n, "text": f"Saved {n} examples to {out}."}

    def status(self) -> dict[str, Any]:
        """Labels with their example counts, and which are learned."""
        with self._command_lock:
            return {
                "labels": self.agent.known_labels(),
                "learned": self.agent.learned_labels(),
                "depth_filter": self.depth_filter is not None,
            }

    @staticmethod
    def _source(info: dict[str, Any] | None) -> str:
        frame_id = (info or {}).get("frame_id") or ""
        return f"ros:{frame_id}" if frame_id else "ros"


# ---------------------------------------------------------------- command line
def register(sub: argparse._SubParsersAction) -> None:
    """Add the `ros` sub-command."""
    d = RosTopics()
    p = sub.add_parser(
        "ros",
        help="run the agent as a ROS 1 node (camera topic in, utterances in, replies out)",
        description="A ROS 1 node that drops into the thesis's Kinect robot: it watches an image topic, answers "
        "utterances published on a String topic and publishes its current recognition. "
        "Needs rospy (bash scripts/setup.d/ros.sh) and a running roscore.",
    )
    add_memory_option(p)
    add_model_options(p)
    add_stream_option(p)
    g = p.add_argument_group("topics (defaults are the thesis's)")
    g.add_argument("--image-topic", default=d.image, help=f"sensor_msgs/Image camera topic (default {d.image})")
    g.add_argument(
        "--depth-topic",
        default=d.depth,
        help=f"sensor_msgs/Image depth topic, read with --depth-filter (default {d.depth})",
    )
    g.add_argument(
        "--input-topic",
        default=d.utterances,
        help=f"std_msgs/String topic of the user's utterances (default {d.utterances})",
    )
    g.add_argument(
        "--output-topic", default=d.replies, help=f"std_msgs/String topic of the agent's replies (default {d.replies})"
    )
    g.add_argument(
        "--control-ns",
        default=d.control,
        metavar="NS",
        help=f"namespace of recognition, reply, learn, forget, save, events, status (default {d.control})",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=2.0,
        metavar="HZ",
        help="how often the current recognition is published (default 2; 0 = never)",
    )
    p.add_argument(
        "--save-dir",
        default=None,
        metavar="DIR",
        help="where save (without a folder) writes snapshots (default: snapshots/ beside the memory)",
    )
    p.add_argument("--node-name", default="fastvg", help="ROS node name (default fastvg)")
    p.add_argument(
        "--master-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the ROS master before giving up (default 10)",
    )
    f = p.add_argument_group("depth background filter (SPEC 2.1; off by default, as in the thesis)")
    f.add_argument(
        "--depth-filter", action="store_true", help="paint white what is not between --depth-near and --depth-far"
    )
    f.add_argument(
        "--depth-near",
        type=float,
        default=DEFAULT_NEAR_M,
        metavar="M",
        help=f"nearest kept distance in metres (default {DEFAULT_NEAR_M})",
    )
    f.add_argument(
        "--depth-far",
        type=float,
        default=DEFAULT_FAR_M,
        metavar="M",
        help=f"farthest kept distance in metres (default {DEFAULT_FAR_M})",
    )
    f.add_argument(
        "--depth-offset",
        type=int,
        nargs=2,
        default=(0, 0),
        metavar=("DX", "DY"),
        help="shift of the depth map against the colour frame, in colour pixels (default 0 0)",
    )
    f.add_argument(
        "--depth-scale",
        type=float,
        default=1.0,
        help="magnification of the depth map about the frame centre (default 1)",
    )
    p.set_defaults(func=run_ros)


def depth_filter_from_args(args: argparse.Namespace) -> DepthFilter | None:
    """The DepthFilter the flags ask for, or None when --depth-filter is off."""
    if not args.depth_filter:
        return None
    try:
        return DepthFilter(
            near=args.depth_near,
            far=args.depth_far,
            dx=args.depth_offset[0],
            dy=args.depth_offset[1],
            scale=args.depth_scale,
        )
    except ValueError as exc:
        raise FastvgError(f"Bad depth filter flags: {exc}.") from None


def topics_from_args(args: argparse.Namespace) -> RosTopics:
    """The topic names the flags ask for."""
    return RosTopics(
        image=args.image_topic,
        depth=args.depth_topic,
        utterances=args.input_topic,
        replies=args.output_topic,
        control=args.control_ns.rstrip("/") or "/fastvg",
    )


def import_rospy() -> Any:
    """rospy, or a FastvgError that says how to install it."""
    try:
        import rospy
    except ImportError:
        raise FastvgError(ROS_INSTALL_HINT) from None
    return rospy


def run_ros(args: argparse.Namespace) -> int:
    """Check ROS and the master, open the agent, run the node until ROS shuts it down."""
    if args.rate < 0:
        raise FastvgError("--rate must be 0 (off) or a positive number of Hz.")
    depth_filter = depth_filter_from_args(args)
    topics = topics_from_args(args)
    rospy = import_rospy()
    wait_for_master(args.master_timeout)
    settings = Settings(encoder=args.encoder, head=args.head, stream_fusion=args.stream_fusion)
    memory_dir = args.memory if args.memory is not None else default_memory_dir()
    with Agent.open(memory_dir, settings) as agent:
        bridge = RobotBridge(agent, depth_filter, args.save_dir)
        run_node(rospy, bridge, topics, args.rate, args.node_name)
    return 0


def wait_for_master(timeout: float) -> None:
    """Return once the ROS master ($ROS_MASTER_URI) answers; FastvgError after timeout seconds."""
    import rosgraph

    deadline = time.monotonic() + max(timeout, 0.0)
    while not rosgraph.is_master_online():
        if time.monotonic() >= deadline:
            raise FastvgError(
                f"No ROS master at {rosgraph.get_master_uri()}. Start `roscore` (or your robot's "
                "launch file) first, or set ROS_MASTER_URI to the robot's master."
            )
        time.sleep(0.2)


def run_node(rospy: Any, bridge: RobotBridge, topics: RosTopics, rate: float, node_name: str = "fastvg") -> None:
    """The rospy glue: subscribe, advertise, spin until shutdown (SIGINT/SIGTERM)."""
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    rospy.init_node(node_name)
    replies = rospy.Publisher(topics.replies, String, queue_size=10)
    reply_json = rospy.Publisher(topics.reply_json, String, queue_size=10)
    events = rospy.Publisher(topics.command("events"), String, queue_size=10)
    recognition = rospy.Publisher(topics.recognition, String, queue_size=1)

    def publish_event(event: dict[str, Any]) -> None:
        events.publish(String(data=json.dumps(event, ensure_ascii=False)))

    def on_image(msg: Any) -> None:
        try:
            bridge.on_image(image_to_rgb(msg), header_info(msg))
        except FastvgError as exc:
            rospy.logwarn_throttle(10, f"fastvg: dropped a frame on {topics.image}: {exc}")

    def on_depth(msg: Any) -> None:
        try:
            bridge.on_depth(depth_to_array(msg))
        except FastvgError as exc:
            rospy.logwarn_throttle(10, f"fastvg: dropped a depth map on {topics.depth}: {exc}")

    def on_utterance(msg: Any) -> None:
        text, payload = bridge.utterance(msg.data)
        replies.publish(String(data=text))
        reply_json.publish(String(data=payload))

    subscribers = [
        rospy.Subscriber(topics.image, Image, on_image, queue_size=1, buff_size=2**24),
        rospy.Subscriber(topics.utterances, String, on_utterance, queue_size=10),
        rospy.Subscriber(topics.command("learn"), String, lambda m: publish_event(bridge.learn(m.data)), queue_size=10),
        rospy.Subscriber(
            topics.command("forget"), String, lambda m: publish_event(bridge.forget(m.data)), queue_size=10
        ),
        rospy.Subscriber(
            topics.command("point"), String, lambda m: publish_event(bridge.on_point(m.data)), queue_size=10
        ),
        rospy.Subscriber(
            topics.command("save"), String, lambda m: publish_event(bridge.save(m.data.strip() or None)), queue_size=10
        ),
    ]
    if bridge.depth_filter is not None:
        subscribers.append(rospy.Subscriber(topics.depth, Image, on_depth, queue_size=1, buff_size=2**24))
    _advertise_services(rospy, bridge, topics)
    log.debug("subscribed to %s", ", ".join(s.name for s in subscribers))
    if rate > 0:

        def tick(_event: Any) -> None:
            payload = bridge.recognition()
            if payload is not None:
                recognition.publish(String(data=payload))

        rospy.Timer(rospy.Duration(1.0 / rate), tick)
    rospy.loginfo(
        f"fastvg: watching {topics.image}, listening on {topics.utterances}, "
        f"answering on {topics.replies}; control under {topics.control}"
    )
    rospy.spin()


def _advertise_services(rospy: Any, bridge: RobotBridge, topics: RosTopics) -> None:
    """std_srvs/Trigger services save, status and recognise, when std_srvs is installed."""
    try:
        from std_srvs.srv import Trigger, TriggerResponse
    except ImportError:
        log.warning("std_srvs is not installed (apt-get install python3-std-srvs): no services, topics only")
        return

    def save(_req: Any) -> Any:
        event = bridge.save()
        return TriggerResponse(success=bool(event["ok"]), message=json.dumps(event, ensure_ascii=False))

    def status(_req: Any) -> Any:
        return TriggerResponse(success=True, message=json.dumps(bridge.status(), ensure_ascii=False))

    def recognise(_req: Any) -> Any:
        payload = bridge.recognition()
        return TriggerResponse(success=payload is not None, message=payload or "no camera frame yet")

    rospy.Service(topics.command("save"), Trigger, save)
    rospy.Service(topics.command("status"), Trigger, status)
    rospy.Service(topics.command("recognise"), Trigger, recognise)
