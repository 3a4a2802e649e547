"""Probe: does recognising the frame's central object region (a proposal crop) beside the whole frame help?

    python benchmarks/focus_probe.py /tmp/sets/table ../shared/datasets/sota /tmp/sets/shelf

Nearest-centroid (SimpleShot) accuracy, 20-way 1- and 5-shot, 200 episodes, EfficientNet-Lite0 features
of the whole frame, of the crop of the proposal nearest the centre among the three largest
(fastvg.grounding.proposals, 10 % margin), and of their normalised sum. Sets from
benchmarks/photo_sets.py; SOTA: José Miguel Cano Santín 2019, CC BY 4.0. Nothing is wired into the agent.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from fastvg.vision.encoders import load_encoder
from fastvg.vision.preprocess import load_image
from fastvg.grounding.proposals import propose
from fastvg.grounding.detector import crop, _usable

enc = load_encoder("efficientnet-lite0")


def feats(root):
    labels = sorted(p.name for p in Path(root).iterdir() if p.is_dir())
    W, C, Y = [], [], []
    for j, l in enumerate(labels):
        for p in sorted(Path(root, l).iterdir())[:20]:
            img = load_image(p)
            h, w = img.shape[:2]
            boxes = [b for b in propose(img, 8) if _usable(b)]
            # the proposal nearest the centre among the 3 largest
            if boxes:
                big = sorted(boxes, key=lambda b: -(b[2] - b[0]) * (b[3] - b[1]))[:3]
                b = min(big, key=lambda b: ((b[0] + b[2]) / 2 - w / 2) ** 2 + ((b[1] + b[3]) / 2 - h / 2) ** 2)
                # a margin of 10% around it
                mx, my = int(0.1 * (b[2] - b[0])), int(0.1 * (b[3] - b[1]))
                b = (max(0, b[0] - mx), max(0, b[1] - my), min(w, b[2] + mx), min(h, b[3] + my))
                c = crop(img, b)
            else:
                c = img
            W.append(img)
            C.append(c)
            Y.append(j)
    return enc.encode(W), enc.encode(C), np.array(Y)


def acc(x, y, ways=20, shots=5, eps=200, seed=0):
    rng = np.random.default_rng(seed)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    labels = np.unique(y)
    out = []
    for _ in range(eps):
        ls = rng.choice(labels, ways, replace=False)
        S, Q, qy = [], [], []
        for k, l in enumerate(ls):
            idx = rng.permutation(np.flatnonzero(y == l))
            S.append(x[idx[:shots]])
            Q.append(x[idx[shots : shots + 10]])
            qy += [k] * len(idx[shots : shots + 10])
        S = np.stack(S)
        m = S.reshape(-1, x.shape[1]).mean(0)
        P = S.mean(1) - m
        P /= np.linalg.norm(P, axis=1, keepdims=True)
        q = np.concatenate(Q) - m
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        out.append(np.mean(np.argmax(q @ P.T, 1) == np.array(qy)))
    return 100 * np.mean(out)


for root in sys.argv[1:]:
    w, c, y = feats(root)
    n = lambda a: a / np.linalg.norm(a, axis=1, keepdims=True)
    mix = n(w) + n(c)
    for shots in (1, 5):
        print(
            Path(root).name,
            f"{shots}-shot",
            "whole %.1f crop %.1f mean %.1f"
            % (acc(w, y, shots=shots), acc(c, y, shots=shots), acc(mix, y, shots=shots)),
            flush=True,
        )
