"""The exported ONNX model against the agent: largest confidence difference on several memories.

    python benchmarks/export_check.py

Memories of 3 to 20 SOTA labels (José Miguel Cano Santín 2019, CC BY 4.0) x 2 to 5 examples; for
each, 40 SOTA frames not taught (every label, taught or not) and 5 noise frames. Prints, per
memory, whether its confidence model is calibrated and the largest |exported - agent| confidence.
"""

import tempfile

import numpy as np
import onnxruntime as ort

from fastvg import Agent, export
from fastvg.data import find_dataset
from fastvg.export import _scores_row
from fastvg.vision.preprocess import list_images, load_image, resize_square

sota = find_dataset("sota")
labels = sorted(p.name for p in sota.iterdir() if p.is_dir())
rng = np.random.default_rng(0)
for n_lab, shots in ((3, 5), (6, 3), (10, 5), (20, 2)):
    chosen = list(rng.choice(labels, n_lab, replace=False))
    with tempfile.TemporaryDirectory() as d, Agent.open(d) as agent:
        agent.import_frames([(l, load_image(list_images(sota / l)[i]), "t") for l in chosen for i in range(shots)])
        b = export.export_model(agent)
        s = ort.InferenceSession(b.onnx, providers=["CPUExecutionProvider"])
        frames = [resize_square(load_image(list_images(sota / l)[i]), 224) for l in labels for i in (10, 17)]
        frames += [rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for _ in range(5)]
        got = s.run(["scores"], {"image": np.stack(frames)})[0]
        want = np.stack([_scores_row(agent, f) for f in frames])
        err = np.abs(got - want).max(axis=1)
        print(
            n_lab,
            shots,
            "calibrated",
            agent.model.confidence.calibrated,
            "max %.2e" % err.max(),
            "share>1e-4",
            (err > 1e-4).mean(),
        )
