"""Features are stored under the encoder's feature key: an int8 model's recipe and its machine's int8 kernels
are part of it, so a memory made under another recipe or on another CPU is encoded again instead of mixing
its old features with new ones."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fastvg.agent import Agent, Settings
from fastvg.vision.encoders import feature_key, FlipAveraged
from fastvg.vision.quantise import QUANTISE_RECIPE_VERSION, QuantisedEfficientNetLite
from grounding_fixtures import HueEncoder, object_image


class RecipeEncoder(HueEncoder):
    """The hue encoder under a recipe: recipe 2's features are recipe 1's scaled, so a mix is visible."""

    def __init__(self, recipe: int) -> None:
        super().__init__()
        self.recipe = recipe
        self.feature_key = f"{self.name}@q{recipe}"

    def encode(self, images):
        return super().encode(images) * np.float32(self.recipe)


def test_plain_encoders_key_by_name_int8_by_recipe() -> None:
    assert feature_key(HueEncoder()) == "test-hue"
    int8 = QuantisedEfficientNetLite.feature_key.fget(  # type: ignore[attr-defined]
        SimpleNamespace(name="efficientnet-lite0-int8", kernel_fingerprint="0123abcd")
    )
    assert int8 == f"efficientnet-lite0-int8@q{QUANTISE_RECIPE_VERSION}-0123abcd"
    assert feature_key(FlipAveraged(RecipeEncoder(3))) == "test-hue@q3-flip"
    assert feature_key(FlipAveraged(HueEncoder())) == "test-hue-flip"


def test_a_memory_made_under_another_recipe_is_encoded_again(tmp_path) -> None:
    rng = np.random.default_rng(0)
    frames = {lbl: [object_image(lbl, rng) for _ in range(3)] for lbl in ("red", "green", "blue")}
    settings = Settings(encoder="test-hue")
    old = RecipeEncoder(1)
    with Agent.open(tmp_path / "m", settings, encoder=old) as agent:
        for lbl, fs in frames.items():
            for f in fs:
                agent.learn(lbl, f)
    new = RecipeEncoder(2)
    with Agent.open(tmp_path / "m", settings, encoder=new) as agent:
        assert new.images == 9  # every stored image encoded again under the new key
        x, labels, _ = agent.memory.feature_matrix(new)
        np.testing.assert_allclose(np.linalg.norm(x, axis=1), 2.0, rtol=1e-5)  # none of recipe 1's rows
        assert agent.recognise(frames["blue"][0])[0].label == "blue"
    again = RecipeEncoder(2)
    with Agent.open(tmp_path / "m", settings, encoder=again) as agent:
        assert again.images == 0  # now stored under recipe 2's key


def test_an_int8_key_names_this_machines_kernels_and_is_stable() -> None:
    """The fingerprint is 8 hex digits, the same for every load of the model and in another process (the
    integer kernels are exact); another machine's kernels give another key, as a changed recipe does."""
    import subprocess
    import sys

    from fastvg.vision.encoders import load_encoder

    a, b = load_encoder("efficientnet-lite0-int8"), load_encoder("efficientnet-lite0-int8")
    fp = a.kernel_fingerprint  # type: ignore[attr-defined]
    assert len(fp) == 8 and int(fp, 16) >= 0 and b.kernel_fingerprint == fp  # type: ignore[attr-defined]
    assert feature_key(a) == f"efficientnet-lite0-int8@q{QUANTISE_RECIPE_VERSION}-{fp}"
    assert feature_key(load_encoder("efficientnet-lite0-int8-flip")) == feature_key(a) + "-flip"
    probe = (
        "from fastvg.vision.encoders import load_encoder as l; print(l('efficientnet-lite0-int8').kernel_fingerprint)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip() == fp, out.stderr
