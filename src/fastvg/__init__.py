"""fastvg: fast visual grounding. Teach a camera-equipped agent the names of objects by showing them.

Public API::

    from fastvg import Agent, Memory, Settings, load_encoder
"""

from fastvg.agent import Agent, ModelView, Reply
from fastvg.config import Settings
from fastvg.dialogue.policy import Prediction
from fastvg.errors import FastvgError
from fastvg.grounding import Detection
from fastvg.memory.store import Memory
from fastvg.vision.encoders import available_encoders, load_encoder

__version__ = "0.1.0"
__all__ = [
    "Agent",
    "Detection",
    "FastvgError",
    "Memory",
    "ModelView",
    "Prediction",
    "Reply",
    "Settings",
    "__version__",
    "available_encoders",
    "load_encoder",
]
