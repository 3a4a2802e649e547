"""The default encoder, and a memory made with another encoder opening under it.

SOTA: José Miguel Cano Santín 2019, CC BY 4.0.
"""

import os

import numpy as np
import pytest

from conftest import SOTA_LABELS, sota_path
from fastvg.agent import Agent
from fastvg.config import DEFAULT_ENCODER, ENCODER_ENV, Settings
from fastvg.vision.encoders import load_encoder
from fastvg.vision.preprocess import load_image

pytest.importorskip("onnxruntime")


@pytest.mark.skipif(bool(os.environ.get(ENCODER_ENV)), reason="$FASTVG_ENCODER names another default")
def test_the_default_is_the_float_lite0_with_normalised_gem(sota):
    assert DEFAULT_ENCODER == "efficientnet-lite0-gem-l2" == Settings().encoder
    enc = load_encoder(DEFAULT_ENCODER)
    assert enc.name == DEFAULT_ENCODER and enc.dim == 1280 and enc.input_size == 224
    assert getattr(enc, "backend", None) == "onnx"  # float ONNX Runtime, not int8: the same on every CPU
    x = enc.encode([load_image(sota_path("apple", 0))])
    assert np.allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-4)


def test_a_memory_taught_with_lite0_opens_with_the_new_default_and_is_encoded_again(sota, tmp_path):
    """Agent.open on a memory whose features are another encoder's: its images are encoded once with the new
    one, the labels are kept and the frames are recognised; reopening does not encode them again."""
    labels = SOTA_LABELS[:3]
    frames = {lbl: [load_image(sota_path(lbl, i)) for i in range(6)] for lbl in labels}
    old = Settings(encoder="efficientnet-lite0")
    with Agent.open(tmp_path / "m", old) as agent:
        for lbl in labels:
            for f in frames[lbl][:5]:
                agent.respond(f"this is a {lbl}", f)
        assert agent.known_labels() == dict.fromkeys(labels, 5)

    new = load_encoder("efficientnet-lite0-gem-l2")  # the memories of the release before move to it so
    calls = []

    class Counting:
        name, dim = new.name, new.dim

        def encode(self, images):
            calls.append(len(images))
            return new.encode(images)

    with Agent.open(tmp_path / "m", Settings(encoder=new.name), encoder=Counting()) as agent:
        assert agent.known_labels() == dict.fromkeys(labels, 5)
        preds = [agent.recognise(frames[lbl][5])[0].label for lbl in labels]
        assert preds == list(labels)
        assert sum(calls) == 15 + 3  # the 15 stored images once, then the 3 frames
        x, _, _ = agent.memory.feature_matrix(agent.encoder)
        assert x.shape == (15, 1280) and np.allclose(x, new.encode([f for lbl in labels for f in frames[lbl][:5]]))
    calls.clear()
    with Agent.open(tmp_path / "m", Settings(encoder=new.name), encoder=Counting()) as agent:
        agent.recognise(frames[labels[0]][5])
        assert sum(calls) == 1  # the stored features are reused


def test_load_encoder_without_a_name_is_the_agents_default():
    from fastvg.config import DEFAULT_ENCODER
    from fastvg.vision.encoders import load_encoder

    assert load_encoder().name == DEFAULT_ENCODER  # features encoded by hand match a memory's
