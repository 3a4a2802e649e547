"""Per-tab dialogue state and the page's undo, over the one shared memory of a server.

Sessions: each browser tab names a session (a random id the page keeps in
sessionStorage, so a reload keeps it); its dialogue (the question pending, the
frame it was about) is its own, the memory is everyone's.

Trash: what the page's Forget and x (remove one example) and the chat's
"forget X" / "undo" remove is kept, with its features, so the toast's Undo can
put it back (``Agent.restore``). An entry lives until it is restored or until
the next example is stored (teaching moves on; an undo after that could
resurrect what the tutor has already replaced), and the trash holds at most
MAX_TRASH_BYTES of pixels (a larger removal is not undoable, and says so).
"""

from __future__ import annotations

import re
import secrets
import threading
from collections import OrderedDict
from typing import TypeGuard

from fastvg.agent import Agent, Conversation, RemovedExample
from fastvg.dialogue.intents import Intent
from fastvg.memory.labels import normalise_label
from fastvg.memory.store import Example

#: Sessions remembered at once; the least recently used is dropped beyond this (a tab left open for days).
MAX_SESSIONS = 64
#: Pixels the trash may hold, all entries together.
MAX_TRASH_BYTES = 256 * 2**20
_SESSION_ID = re.compile(r"^[A-Za-z0-9_-]{8,64}$")


class Sessions:
    """The dialogue of every browser session (tab), by the id the page sends."""

    def __init__(self, limit: int = MAX_SESSIONS) -> None:
        self.limit = limit
        self._lock = threading.Lock()
        self._by_id: OrderedDict[str, Conversation] = OrderedDict()

    @staticmethod
    def valid(session_id: object) -> TypeGuard[str]:
        """Whether an id is one the page could have made (8 to 64 letters, digits, - and _)."""
        return isinstance(session_id, str) and bool(_SESSION_ID.match(session_id))

    @staticmethod
    def new_id() -> str:
        """A fresh random session id."""
        return secrets.token_urlsafe(16)

    def get(self, session_id: str) -> Conversation:
        """The conversation of a session, a new one for an id not seen (or forgotten) yet."""
        with self._lock:
            conv = self._by_id.pop(session_id, None) or Conversation()
            self._by_id[session_id] = conv
            while len(self._by_id) > self.limit:
                self._by_id.popitem(last=False)
            return conv


class Trash:
    """Removed examples kept for the page's Undo, by a token the removal returns."""

    def __init__(self, max_bytes: int = MAX_TRASH_BYTES) -> None:
        self.max_bytes = max_bytes
        self._lock = threading.Lock()
        self._entries: OrderedDict[str, tuple[str, list[RemovedExample]]] = OrderedDict()

    def _size(self) -> int:
        return sum(r.pixels.nbytes for _, items in self._entries.values() for r in items)

    def keep(self, what: str, removed: list[RemovedExample]) -> str | None:
        """Keep removed examples; returns the token that restores them (None: too large to keep, or nothing)."""
        size = sum(r.pixels.nbytes for r in removed)
        if not removed or size > self.max_bytes:
            return None
        token = secrets.token_urlsafe(12)
        with self._lock:
            self._entries[token] = (what, removed)
            while self._size() > self.max_bytes:
                self._entries.popitem(last=False)
        return token

    def take(self, token: str) -> tuple[str, list[RemovedExample]] | None:
        """The entry of a token, removed from the trash (None when it is gone)."""
        with self._lock:
            return self._entries.pop(token, None)

    def clear(self) -> None:
        """Empty the trash (a new example was stored)."""
        with self._lock:
            self._entries.clear()


def at_risk(agent: Agent, intent: Intent, conversation: Conversation) -> list[Example]:
    """The stored examples an utterance may remove, read before it is answered (so they can be put back)."""
    memory = agent.memory
    if intent.kind == "forget" and intent.label:
        try:
            return memory.examples(normalise_label(intent.label))
        except Exception:  # an invalid label: the dialogue says why, nothing is removed
            return []
    if intent.kind == "undo":
        last = memory.last_example()
        return [last] if last is not None else []
    if intent.kind == "yes" and conversation.state.awaiting == "forget_all":
        return memory.examples()
    return []
