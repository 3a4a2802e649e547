"""`fastvg chat`: talk to the agent in a terminal, or pipe a scripted session through it.

Replies are printed as ``S> ...`` on stdout, one per utterance. Lines that
start with ``/`` drive the session: ``/show PATH`` (put an image in front of a
``--camera sim``), ``/point X Y`` and ``/box X0 Y0 X1 Y1`` (point at an object,
in pixels of the frame, for the next utterance: "What is this?" or "This is
a/an X."; an utterance may follow on the same line), ``/quit``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING, TextIO

from fastvg.agent import Agent
from fastvg.config import Settings, default_memory_dir
from fastvg.data import with_fetch_hint
from fastvg.dialogue.intents import needs_frame
from fastvg.errors import CameraError, FastvgError, InvalidImageError
from fastvg.grounding import Pointing
from fastvg.interfaces.options import add_camera_option, add_memory_option, add_model_options, add_stream_option
from fastvg.vision.frames import SimulatedCamera, open_camera, stream_key

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from fastvg.interfaces.preview import PreviewWindow

PROMPT = "U> "


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `chat` sub-command."""
    p = sub.add_parser(
        "chat",
        help="talk to the agent in the terminal (or pipe utterances in)",
        description='Teach the agent: "This is an apple.", ask "What is this?". '
        "With --camera sim, a line /show PATH shows an image.",
    )
    add_camera_option(p)
    add_memory_option(p)
    add_model_options(p)
    add_stream_option(p)
    p.add_argument(
        "--preview",
        action="store_true",
        help="show the live frame and the current best guess in a window (needs a display)",
    )
    p.set_defaults(func=run_chat)


def say(out: TextIO, text: str) -> None:
    """Print one system line and flush, so that a reply printed is a reply the tutor saw."""
    out.write(f"S> {text}\n")
    out.flush()


def run_chat(args: argparse.Namespace) -> int:
    """Open the camera and the agent, then answer stdin line by line until exit or end of input."""
    try:
        camera = open_camera(args.camera)
    except CameraError as exc:
        print(f"fastvg: error: {with_fetch_hint(str(exc), args.camera)}", file=sys.stderr)
        return 2
    settings = Settings(encoder=args.encoder, head=args.head, stream_fusion=args.stream_fusion)
    memory_dir = args.memory if args.memory is not None else default_memory_dir()
    if hasattr(sys.stdin, "reconfigure"):  # bytes that are not UTF-8 reach the parser, which refuses them
        sys.stdin.reconfigure(errors="surrogateescape")
    with camera, Agent.open(memory_dir, settings) as agent:
        preview = start_preview(camera, agent) if args.preview else None
        try:
            return chat_loop(agent, camera, sys.stdin, sys.stdout, interactive=sys.stdin.isatty())
        finally:
            if preview is not None:
                preview.close()


def chat_loop(agent: Agent, camera, inp: TextIO, out: TextIO, interactive: bool = False) -> int:
    """The read-reply loop of the terminal chat. Returns 0 on exit or end of input."""
    known = agent.known_labels()
    pointing: Pointing = {}  # point / box of the next utterance (/point, /box)
    if interactive:
        n = len(known)
        say(out, f'Hello! I know {n} label{"s" if n != 1 else ""}. Say "help" to see what you can say.')
    while True:
        if interactive:
            out.write(PROMPT)
            out.flush()
        line = inp.readline()
        if not line:
            return 0
        text = line.strip()
        if not text:
            continue
        if text.startswith(("/point", "/box")):
            try:
                pointing, text = pointing_command(text)
            except FastvgError as exc:
                say(out, str(exc))
                continue
            if not text:
                say(out, f"Pointing {describe_pointing(pointing)} for the next utterance.")
                continue
        if text.startswith("/"):
            if handle_command(text, camera, out):
                return 0
            continue
        frame = None
        try:
            if needs_frame(text):
                frame = camera.read()
            reply = agent.respond(
                text,
                frame,
                source=getattr(camera, "description", "camera"),
                stream=stream_key(camera),  # a live camera's question reads its last frames (the preview's too)
                **(pointing if frame is not None else {}),
            )
        except InvalidImageError as exc:
            say(out, f"I can't use this frame: {exc}")
            continue
        except FastvgError as exc:
            say(out, str(exc))
            continue
        except Exception as exc:  # a bug fails this turn, not the session (the store is transactional)
            log.info("the turn %r failed", text, exc_info=True)
            say(
                out,
                f"Sorry, that went wrong inside fastvg ({type(exc).__name__}); what was stored is safe. "
                "Start it as `fastvg -v chat ...` to see the details, and report them.",
            )
            continue
        finally:
            if frame is not None:
                pointing = {}  # a gesture is about one utterance
        say(out, reply.text)
        if reply.intent == "help":  # the dialogue's help, then what only this terminal understands
            say(out, chat_commands_help(camera))
        if reply.done:
            return 0


def chat_commands_help(camera) -> str:
    """The terminal's own /commands, for the help it prints after the dialogue's (which knows nothing of them)."""
    pointing = "/point X Y or /box X0 Y0 X1 Y1 (what the next utterance is about, in pixels of the frame)"
    if isinstance(camera, SimulatedCamera):
        return (
            f"In this terminal: /show PATH (put an image in front of the camera), /hide (take it away), "
            f"{pointing}, /quit."
        )
    return f"In this terminal: {pointing}, /quit. (/show PATH works with --camera sim.)"


def handle_command(text: str, camera, out: TextIO) -> bool:
    """Carry out a /command; True when the session should end."""
    cmd, _, arg = text.partition(" ")
    arg = arg.strip()
    if cmd in ("/quit", "/exit"):
        return True
    if cmd == "/show":
        if not isinstance(camera, SimulatedCamera):
            say(out, "/show works with --camera sim; this camera shows what it sees.")
            return False
        if not arg:
            say(out, "Usage: /show PATH-TO-IMAGE")
            return False
        try:
            camera.show(arg)
        except InvalidImageError as exc:
            say(out, f"I can't show that: {with_fetch_hint(str(exc), arg)}")
        return False
    if cmd == "/hide":
        if isinstance(camera, SimulatedCamera):
            camera.clear()
        return False
    say(out, f"Unknown command {cmd}. Use /show PATH, /hide, /point X Y, /box X0 Y0 X1 Y1 or /quit.")
    return False


def pointing_command(text: str) -> tuple[Pointing, str]:
    """ "/point X Y [utterance]" or "/box X0 Y0 X1 Y1 [utterance]" -> (respond()'s point / box, the utterance)."""
    cmd, _, rest = text.partition(" ")
    n = 2 if cmd == "/point" else 4
    words = rest.split()
    usage = "Usage: /point X Y or /box X0 Y0 X1 Y1 (pixels), optionally followed by what you say."
    if cmd not in ("/point", "/box") or len(words) < n:
        raise FastvgError(usage)
    try:
        v = [float(w.rstrip(",")) for w in words[:n]]
    except ValueError:
        raise FastvgError(usage) from None
    rest_text = " ".join(words[n:])
    if n == 2:
        return {"point": (v[0], v[1])}, rest_text
    return {"box": (v[0], v[1], v[2], v[3])}, rest_text


def describe_pointing(pointing: Pointing) -> str:
    """ "at (120, 80)" or "at the box (10, 10, 200, 150)", for the confirmation line."""
    if "point" in pointing:
        x, y = pointing["point"]
        return f"at ({x:g}, {y:g})"
    return "at the box (" + ", ".join(f"{v:g}" for v in pointing.get("box", ())) + ")"


def start_preview(camera, agent: Agent) -> PreviewWindow:
    """A window with the live frame and the best guess, refreshed in a thread; close() it when done."""
    from fastvg.interfaces.preview import PreviewWindow

    window = PreviewWindow(camera, agent)
    window.start()
    return window
