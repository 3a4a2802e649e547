"""fastvg: fast visual grounding. Teach a camera-equipped agent the names of objects by showing them.

Public API::

    from fastvg import Agent, Memory, Settings, load_encoder
"""

import os

# numpy's BLAS does fastvg's products: small ones (a frame against the prototypes, the confidence fits) that
# a second BLAS thread cannot speed up, beside ONNX Runtime's own threads. On a shared 2-core machine a
# second BLAS thread mostly waits for a core: one thread made learning 1.7-3x and matching 3-4x faster under
# load, and a 10,000-label retrain 2.9x (docs/speed.md). Set before numpy loads its BLAS; a value the
# user set wins, and a program that imported numpy before fastvg keeps its own.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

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
