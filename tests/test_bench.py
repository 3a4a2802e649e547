"""`fastvg bench --quick`: the JSON has every figure, each sane; bench memories are real, consistent stores.

Timings are not asserted (the machine is shared); structure, units and the
bench's own sanity checks are. SOTA: José Miguel Cano Santín (2019), CC BY 4.0.
"""

import json
import math

import numpy as np
import pytest

from fastvg.bench import PER_LABEL, SotaBank, bench_label, build_memory, format_table
from fastvg.cli import main
from fastvg.config import DEFAULT_ENCODER
from fastvg.memory.store import Memory


@pytest.fixture(scope="module")
def quick_result(sota):
    import io
    from contextlib import redirect_stdout

    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["bench", "--quick", "--json", "--sota", str(sota)]) == 0
    return json.loads(out.getvalue())


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and v > 0


def test_json_has_every_figure(quick_result):
    r = quick_result
    for key in (
        "encode_ms_per_image_batch32",
        "encode_ms_per_image_batch32_torch",
        "encode_ms_single_frame",
        "encode_ms_single_frame_torch",
    ):
        assert _positive(r[key]), key
    assert r["encoder"] == DEFAULT_ENCODER and r["encoder_backend"] == "onnx" and r["head"] == "prototype"
    assert r["sizes"] == [10, 100] and "cold_start_s_10000" in r and r["cold_start_s_10000"] is None
    for key in (
        "recognise_ms",
        "recognise_ms_baseline",
        "learn_ms",
        "learn_ms_baseline",
        "cold_start_s",
        "feature_load_s",
        "feature_load_s_baseline",
        "update_ms",
    ):
        assert set(r[key]) == {"10", "100"}, key
        assert all(_positive(v) for v in r[key].values()), key
    assert _positive(r["cold_start_process_s"]) and r["cold_start_process_error"] is None
    assert _positive(r["rss_mb"]["peak"]) and r["rss_mb"]["peak"] >= r["rss_mb"]["start"]


def test_figures_are_sane(quick_result):
    r = quick_result
    assert r["learn_uses_label"] is True
    for n in ("10", "100"):
        assert r["replies"][n]["learn_reply"] == "I am learning bench object."
        assert r["replies"][n]["cold_start_reply"].endswith(("Am I right?", "Please, tell me.", "?"))
        assert r["recognise_speedup"][n] == pytest.approx(r["recognise_ms_baseline"][n] / r["recognise_ms"][n])
    assert r["recognise_top1"]["10"] >= 0.8  # the first 20 labels are SOTA's real features
    assert r["gate_max_diff"]["100"] < 1e-3  # the gate over the best-ranked labels agrees with the full one
    # a new frame is encoded and matched: it costs at least a single-frame encode (the cache did not answer)
    assert r["recognise_new_frame_ms"]["100"] > 0.5 * r["recognise_new_frame_ms_baseline"]["100"] > 0
    # per image, a batch of 32 cannot be slower than 30 single frames would be
    assert r["encode_ms_per_image_batch32"] < 30 * r["encode_ms_single_frame"]
    table = format_table(r)
    assert "recognise, 100 labels x 5" in table and "learn a new label, 10 labels known" in table
    assert "Cano Santín" in table


def test_bench_memory_is_a_consistent_store_of_real_features(sota, encoder, tmp_path):
    bank = SotaBank(sota, encoder)
    build_memory(tmp_path / "m", bank, 25, encoder)
    with Memory.open(tmp_path / "m", readonly=True) as mem:
        assert mem.check().ok
        counts = mem.labels()
        assert len(counts) == 25 and set(counts.values()) == {PER_LABEL}
        x, labels, _ = mem.feature_matrix(encoder)
    first = [i for i, lbl in enumerate(labels) if lbl == bench_label(bank, 0)]
    np.testing.assert_array_equal(x[first], bank.features[0][:PER_LABEL])  # real SOTA features, unperturbed
    copy = [i for i, lbl in enumerate(labels) if lbl == bench_label(bank, 21)]
    assert bench_label(bank, 21) != bench_label(bank, 1) and len(copy) == PER_LABEL
    ratio = x[copy] / np.maximum(bank.features[1][:PER_LABEL], 1e-6)
    assert not np.allclose(ratio, 1.0)  # perturbed copies of label 1's features
    cos = np.sum(x[copy] * bank.features[1][:PER_LABEL], axis=1) / (
        np.linalg.norm(x[copy], axis=1) * np.linalg.norm(bank.features[1][:PER_LABEL], axis=1)
    )
    assert np.all(cos > 0.8)


def test_bench_memory_is_left_as_an_import_leaves_one(sota, encoder, tmp_path, monkeypatch):
    """The region views the region model reads are stored (Agent.stored_views, as an import does) and the
    confidence model is kept: the bench's cold start opens a memory that has been used, fitting none of them."""
    import fastvg.agent as agent_module
    from fastvg.agent import Agent
    from fastvg.bench import bench_settings
    from fastvg.fewshot.regions import REGION_SIDE, calibration_rows
    from fastvg.vision.encoders import feature_key

    build_memory(tmp_path / "m", SotaBank(sota, encoder), 25, encoder)
    with Memory.open(tmp_path / "m", readonly=True) as mem:
        examples = mem.examples()
        views = mem.check().encoders[f"{feature_key(encoder)}@region{REGION_SIDE}"]
    assert views == len(calibration_rows([e.label for e in examples], [e.id for e in examples])) == 100
    monkeypatch.setattr(agent_module, "fit_confidence", lambda *a, **k: pytest.fail("the open refitted"))
    with Agent.open(tmp_path / "m", bench_settings(encoder), encoder=encoder) as agent:
        assert agent.model.confidence.calibrated


def test_encoder_figures_of_an_int8_default_leave_out_the_torch_baseline(sota, monkeypatch):
    """An int8 default (no torch twin) measures ONNX Runtime and marks torch unavailable, instead of failing."""
    import fastvg.bench as bench

    monkeypatch.setattr(bench, "DEFAULT_ENCODER", "efficientnet-lite0-int8")
    out = bench.measure_encoders(SotaBank(sota, bench.load_encoder("efficientnet-lite0-int8")), repeats=1)
    assert out["encode_torch_available"] is False and _positive(out["encode_ms_single_frame"])
    assert out["encode_speedup_single_frame"] is None
