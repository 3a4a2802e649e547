"""`fastvg chat --preview`: a window with the live frame and the current best guess, as KILLE showed.

Tk runs in its own thread; it reads the camera's latest frame without
advancing a replayed folder, recognises it a few times a second and draws the
best label and score under the picture.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from fastvg.agent import Agent
from fastvg.errors import FastvgError
from fastvg.memory.labels import spoken_label
from fastvg.vision.frames import OpenCVCamera, stream_key

REFRESH_MS = 200


def caption(agent: Agent, frame: np.ndarray | None, stream: str | None = None) -> str:
    """The text under the preview: best label and score, or why there is none.

    stream: the live camera's key (vision.frames.stream_key): its last frames of the same object count too."""
    if frame is None:
        return "no frame"
    preds = agent.recognise(frame, stream=stream)
    if not preds:
        return "nothing learned yet"
    best = preds[0]
    return f"{spoken_label(best.label)}  {best.score:.2f}"


class PreviewWindow:
    """A Tk window showing camera frames and the agent's best guess."""

    def __init__(self, camera, agent: Agent) -> None:
        if not os.environ.get("DISPLAY"):
            raise FastvgError("--preview needs a display (DISPLAY is not set); run without --preview.")
        self.camera = camera
        self.agent = agent
        self.stop = threading.Event()
        #: the caption drawn last, and how many frames were drawn (for tests and status lines)
        self.last_caption = ""
        self.frames_drawn = 0

    def _frame(self) -> np.ndarray | None:
        if isinstance(self.camera, OpenCVCamera):
            return self.camera.read()
        return self.camera.read() if not hasattr(self.camera, "files") else self.camera.last

    def start(self) -> threading.Event:
        """Run the window in a daemon thread; set the returned event (or call close()) to close it."""
        self._thread = threading.Thread(target=self._run, name="fastvg-preview", daemon=True)
        self._thread.start()
        return self.stop

    def close(self, timeout: float = 5.0) -> None:
        """Close the window and wait for its thread, so that the display may go away afterwards
        (Xlib ends the whole process when its display dies under a live window)."""
        self.stop.set()
        thread = getattr(self, "_thread", None)
        if thread is not None:
            thread.join(timeout)

    def _run(self) -> None:
        import gc

        self._window_loop()
        # Tk objects must be freed in the thread that made them: Tcl aborts the whole process when a
        # garbage collection in another thread deletes them (tick, its closure and the images form cycles)
        gc.collect()

    def _window_loop(self) -> None:
        import tkinter as tk

        from PIL import Image, ImageTk

        root = tk.Tk()
        root.title("fastvg preview")
        picture = tk.Label(root)
        picture.pack()
        text = tk.Label(root, font=("Helvetica", 16))
        text.pack()
        # the image on show: Tk keeps no Python reference to it, so without this one it would be freed
        photo: ImageTk.PhotoImage | None = None

        def tick() -> None:
            nonlocal photo
            if self.stop.is_set():
                root.destroy()
                return
            frame = self._frame()
            try:
                self.last_caption = caption(self.agent, frame, stream_key(self.camera))
            except FastvgError as exc:
                self.last_caption = str(exc)
            text.configure(text=self.last_caption)
            if frame is not None:
                photo = ImageTk.PhotoImage(Image.fromarray(frame))
                picture.configure(image=photo)
                self.frames_drawn += 1
            root.after(REFRESH_MS, tick)

        root.after(0, tick)
        root.mainloop()
        photo = None
