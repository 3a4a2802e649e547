"""Every image is encoded once; two encoders' features never mix."""

import numpy as np

from conftest import generated_path
from fastvg.vision.cache import FeatureCache, encode_files


class CountingEncoder:
    """Wraps the real encoder and counts the frames it is asked to encode."""

    def __init__(self, inner, name=None):
        self.inner, self.dim, self.name, self.calls = inner, inner.dim, name or inner.name, 0

    def encode(self, images):
        self.calls += len(images)
        return self.inner.encode(images)


def test_cache_hits_skip_encoding_and_keys_by_encoder(tmp_path, encoder):
    cache = FeatureCache(tmp_path / "f.sqlite3")
    paths = [generated_path("pen", i) for i in range(4)]
    enc = CountingEncoder(encoder)
    first = encode_files(enc, paths, cache)
    assert enc.calls == 4
    second = encode_files(enc, paths + [generated_path("pen", 4)], cache)
    assert enc.calls == 5  # only the new image
    np.testing.assert_array_equal(first, second[:4])
    other = CountingEncoder(encoder, name="another-encoder")
    encode_files(other, paths, cache)
    assert other.calls == 4  # a different encoder name never reuses these features
    cache.close()
