"""The thesis experiments in their reduced form (--quick): output files, table shape, numbers in range.

Real data (SOTA: Cano Santín 2019, CC BY 4.0; Omniglot: Lake et al. 2015) and the real encoder.
The full runs are `fastvg experiment N` (see docs/results.md), not tests.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import OMNIGLOT, SOTA

from fastvg.errors import DatasetError


def _opts(tmp_path, **kw):
    from fastvg.experiments.thesis import Options

    return Options(out=tmp_path / "out", quick=True, sota=SOTA, omniglot=OMNIGLOT, **kw)


def _check_written(tmp_path, number: int) -> dict:
    out = tmp_path / "out"
    md = (out / f"experiment{number}.md").read_text()
    payload = json.loads((out / f"experiment{number}.json").read_text())
    assert md.startswith(f"## Experiment {number}:") and "| model |" in md
    for plot in payload["plots"]:
        png = (out / plot).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    return payload


def _cells(payload: dict) -> list[dict]:
    found = []

    def walk(node):
        if isinstance(node, dict):
            if {"fixed", "repeats", "mean"} <= set(node):
                found.append(node)
            else:
                for v in node.values():
                    walk(v)

    walk(payload["figures"]["cells"])
    return found


def _in_range(cells: list[dict]) -> None:
    assert cells
    for c in cells:
        assert 0.0 <= c["fixed"] <= 1.0 and all(0.0 <= r <= 1.0 for r in c["repeats"])
        assert c["train_s"] is not None and c["train_s"] >= 0


def test_mean_ci95_uses_students_t():
    from fastvg.experiments.report import mean_ci95

    m, ci = mean_ci95([0.5, 0.7])
    assert m == pytest.approx(0.6) and ci == pytest.approx(12.706 * np.std([0.5, 0.7], ddof=1) / math.sqrt(2))
    assert math.isnan(mean_ci95([0.4])[1])


def test_table_has_thesis_row_and_difference():
    from fastvg.experiments.report import Cell, Table, comparison_rows

    cells = {"5-way 1-shot": Cell(fixed=0.7, repeats=[0.8, 0.9], encode_s=1.0, train_s=0.01)}
    t = Table("t", ["5-way 1-shot", "5-way 5-shot"])
    t.rows += comparison_rows("ours", cells, t.columns, {"5-way 1-shot": 0.66})
    md = t.markdown()
    assert "| ours | 85.0% ± 63.5 (fixed 70.0%) |  |" in md
    assert "| thesis | 66.0% |  |" in md and "+19.0 pt" in md and "10.0 ms" in md


def test_experiment_3_quick(sota, tmp_path):
    from fastvg.experiments.report import write_result
    from fastvg.experiments.thesis import experiment_3

    res = experiment_3(_opts(tmp_path))
    write_result(res, tmp_path / "out")
    payload = _check_written(tmp_path, 3)
    cells = payload["figures"]["cells"]
    assert set(cells) == {"efficientnet-lite0", "conv4-sota"}
    lite0 = cells["efficientnet-lite0"]["efficientnet-lite0 + prototype"]
    assert set(lite0) == {"5-way 1-shot", "5-way 5-shot", "20-way 1-shot"}
    _in_range(_cells(payload))
    # the pretrained encoder is far above chance (20%) at 5-way 5-shot
    assert lite0["5-way 5-shot"]["fixed"] >= 0.6
    # queries are the fixed 10 images per label; conv4-sota never trained on them
    split = payload["figures"]["query_split"]
    assert len(split) == 20 and all(len(v) == 10 for v in split.values())
    assert "queries excluded" in payload["figures"]["conv4_sota"]["data"]
    assert "VGG16 pretrained on ImageNet" in (tmp_path / "out" / "experiment3.md").read_text()
    # SOTA's cup18.png is cup14.png again: kept here (20-way 10-shot needs 20 images per label), and said so
    assert any("Kept, as in the thesis" in n and "cup/cup18.png" in n for n in payload["notes"])


def test_experiment_4_quick_generates_support_from_pools_only(sota, tmp_path):
    from fastvg.experiments.report import write_result
    from fastvg.experiments.thesis import experiment_4

    res = experiment_4(_opts(tmp_path))
    write_result(res, tmp_path / "out")
    payload = _check_written(tmp_path, 4)
    assert payload["figures"]["support_from"] == "generated"
    assert any("GENERATED from SOTA by augmentation" in n for n in payload["notes"])
    assert any("Left out as exact duplicates" in n and "cup/cup18.png" in n for n in payload["notes"])
    gen = tmp_path / "out" / "sota-augmented"
    assert sorted(p.name for p in gen.iterdir()) == sorted(p.name for p in sota.iterdir() if p.is_dir())
    assert len(list((gen / "apple").glob("*.png"))) == 2
    models = list(payload["figures"]["cells"])
    assert any("external images as target" in m for m in models)
    assert any("SOTA images as target" in m for m in models)
    _in_range(_cells(payload))


def test_experiment_4_support_from_a_tree_with_a_label_map(sota, tmp_path):
    from fastvg.experiments.thesis import experiment_4, read_label_map

    ext = tmp_path / "ext"
    for label, name in (
        ("apple", "manzana"),
        ("banana", "platano"),
        ("book", "libro"),
        ("boot", "bota"),
        ("bottle", "botella"),
    ):
        (ext / name).mkdir(parents=True)
        for i in (18, 19):
            (ext / name / f"{i}.png").write_bytes((sota / label / f"{label}{i}.png").read_bytes())
    (tmp_path / "map.csv").write_text(
        "# external,sota\nmanzana,apple\nplatano,banana\nlibro,book\nbota,boot\nbotella,bottle\n"
    )
    assert read_label_map(tmp_path / "map.csv")["libro"] == "book"
    res = experiment_4(_opts(tmp_path, support_from=ext, label_map=tmp_path / "map.csv"))
    assert any("5 labels matched" in n for n in res.notes)
    with pytest.raises(DatasetError, match="label-map"):
        experiment_4(_opts(tmp_path, support_from=ext))


def test_experiment_5_quick_through_the_cli(sota, tmp_path):
    from fastvg.cli import main

    rc = main(["experiment", "5", "--quick", "--out", str(tmp_path / "out"), "--sota", str(SOTA)])
    assert rc == 0
    payload = _check_written(tmp_path, 5)
    cells = payload["figures"]["cells"]
    assert len(cells) == 2 and any("balanced (" in k for k in cells)
    for by_label in cells.values():
        assert len(by_label) == 3 and all(set(row) == {"1 shot", "5 shots"} for row in by_label.values())
    _in_range(_cells(payload))
    assert sorted(payload["plots"]) == ["experiment5-prototype-balanced.png", "experiment5-prototype-unbalanced.png"]


@pytest.mark.skipif(not (OMNIGLOT / "images_evaluation.npz").is_file(), reason="Omniglot not at hand")
def test_experiment_1_quick(tmp_path, monkeypatch):
    from fastvg.experiments.report import write_result
    from fastvg.experiments.thesis import experiment_1

    monkeypatch.setenv("FASTVG_CACHE", str(tmp_path / "cache"))
    res = experiment_1(_opts(tmp_path))
    write_result(res, tmp_path / "out")
    payload = _check_written(tmp_path, 1)
    row = payload["figures"]["cells"]["conv4-omniglot + prototype (online)"]
    episodic = payload["figures"]["cells"]["conv4-omniglot + matching (episodic: meta-trained on background)"]
    assert set(episodic) == set(row)
    assert set(row) == {"5-way 1-shot", "5-way 5-shot", "20-way 1-shot"}
    _in_range(_cells(payload))
    # even a few seconds of training on 30 background characters is far above chance on new characters
    assert row["5-way 5-shot"]["fixed"] > 0.4
    assert "thesis MN" in (tmp_path / "out" / "experiment1.md").read_text()
    # quick runs never overwrite the real trained encoder
    assert not (tmp_path / "cache" / "models").exists()


def test_experiment_2_on_a_generated_miniimagenet_tree(sota, tmp_path):
    from fastvg.experiments.miniimagenet import load_miniimagenet, load_split
    from fastvg.experiments.report import write_result
    from fastvg.experiments.thesis import experiment_2, generate_miniimagenet_tree

    root = generate_miniimagenet_tree(sota, tmp_path / "mini", per_label=10)
    splits = load_miniimagenet(root)
    assert [len(splits[s].classes) for s in ("train", "val", "test")] == [8, 4, 8]
    assert len(splits["test"]) == 80 and (root / "train.csv").read_text().startswith("filename,label\n")
    res = experiment_2(_opts(tmp_path, miniimagenet=root))
    write_result(res, tmp_path / "out")
    payload = _check_written(tmp_path, 2)
    models = list(payload["figures"]["cells"])
    assert any(m.startswith("conv4 trained on train+val") for m in models)
    assert any("(ImageNet)" in m for m in models)
    assert sum("(episodic: meta-trained on train)" in m for m in models) == 2
    assert any("Skipped" in n and "20-way 1-shot" in n for n in payload["notes"])
    _in_range(_cells(payload))
    (root / "val.csv").write_text("filename,label\nmissing.jpg,n1\n")
    with pytest.raises(DatasetError, match="does not exist"):
        load_split(root, "val")


def test_experiment_2_without_data_says_how_to_get_it(tmp_path):
    from fastvg.experiments.miniimagenet import load_miniimagenet

    with pytest.raises(DatasetError, match="train.csv, val.csv, test.csv"):
        load_miniimagenet(None)
    with pytest.raises(DatasetError, match="not a folder"):
        load_miniimagenet(tmp_path / "nowhere")


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--heads", "foo"], "Unknown head 'foo' in --heads"),
        (["--encoders", "vgg16"], "Unknown encoder 'vgg16' in --encoders"),
        (["--repeats", "-1"], "--repeats must be at least 0"),
        (["--train-budget", "0"], "--train-budget must be above 0"),
    ],
)
def test_bad_options_are_refused_before_anything_runs(tmp_path, capsys, monkeypatch, argv, message):
    from fastvg.cli import main
    from fastvg.experiments import thesis

    monkeypatch.setattr(thesis, "run_experiments", lambda *a: pytest.fail("ran before the options were checked"))
    assert main(["experiment", "3", "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
