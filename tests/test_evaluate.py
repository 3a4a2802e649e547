"""`fastvg evaluate` / `calibration` / `train-episodic` on an ImageFolder tree, and the evaluate API.

The tree is made of links to SOTA images (Cano Santín 2019, CC BY 4.0) read in place.
"""

import json
from typing import ClassVar

import numpy as np
import pytest
from conftest import SOTA_LABELS, sota_path

from fastvg.cli import main
from fastvg.fewshot import create_head
from fastvg.fewshot.evaluation import evaluate

LABELS = SOTA_LABELS[:6]


@pytest.fixture(scope="module")
def tree(tmp_path_factory, sota):
    root = tmp_path_factory.mktemp("tree") / "objects"
    for lbl in LABELS:
        (root / lbl).mkdir(parents=True)
        for i in range(8):
            (root / lbl / f"img{i}.png").symlink_to(sota_path(lbl, i))
    return root


class _Spy:
    """A prototype head that records every row it is fitted on and asked about."""

    name = "spy"
    seen_support: ClassVar[list] = []
    seen_query: ClassVar[list] = []

    def __init__(self, seed=0):
        self._head = create_head("prototype")

    def fit(self, x, labels):
        self._head.fit(x, labels)
        self.classes_ = self._head.classes_
        self.seen_support.append({r.tobytes() for r in np.asarray(x)})
        return self

    def predict_proba(self, x):
        self.seen_query.append({r.tobytes() for r in np.asarray(x)})
        return self._head.predict_proba(x)


@pytest.mark.parametrize("protocol", ["standard", "thesis"])
def test_evaluate_never_lets_a_query_into_the_support(sota_features, protocol):
    _Spy.seen_support, _Spy.seen_query = [], []
    # SOTA's cup14.png and cup18.png are the same picture: load_imagefolder keeps it once, as here
    features = {**sota_features, "cup": np.delete(sota_features["cup"], 18, axis=0)}
    res = evaluate(features, ways=5, shots=5, queries=10, episodes=12, seed=0, head=_Spy, protocol=protocol)
    assert len(_Spy.seen_support) == len(_Spy.seen_query) == 12
    for support, query in zip(_Spy.seen_support, _Spy.seen_query):
        assert support and query and support.isdisjoint(query)
    assert 0.8 <= res.accuracy <= 1.0 and 0 < res.ci95 < 0.1 and len(res.accuracies) == 12


def test_evaluate_json(tree, capsys):
    assert (
        main(
            [
                "evaluate",
                str(tree),
                "--ways",
                "3",
                "--shots",
                "2",
                "--queries",
                "4",
                "--episodes",
                "5",
                "--seed",
                "1",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    for key in ("accuracy", "ci95", "ways", "shots", "episodes", "fit_ms", "predict_ms", "encode_ms_per_image"):
        assert key in out
    assert out["ways"] == 3 and out["shots"] == 2 and out["episodes"] == 5 and out["head"] == "prototype"
    assert out["accuracy"] > 0.6 and out["encode_ms_per_image"] > 0


def test_evaluate_text_with_calibration_and_matching(tree, capsys):
    assert (
        main(
            [
                "evaluate",
                str(tree),
                "--ways",
                "4",
                "--shots",
                "3",
                "--queries",
                "5",
                "--episodes",
                "3",
                "--head",
                "matching",
                "--calibration",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "accuracy" in out and "(95% CI)" in out and "ms/image" in out and "ECE" in out and "AUROC" in out


def test_train_episodic_then_evaluate_the_saved_head(tree, tmp_path, capsys):
    head = tmp_path / "mn.npz"
    assert (
        main(
            [
                "train-episodic",
                str(tree),
                "--labels",
                ",".join(LABELS[:4]),
                "--ways",
                "3",
                "--shots",
                "2",
                "--queries",
                "2",
                "--episodes",
                "20",
                "--out",
                str(head),
            ]
        )
        == 0
    )
    assert head.is_file() and "Saved matching" in capsys.readouterr().out
    assert (
        main(
            [
                "evaluate",
                str(tree),
                "--exclude",
                ",".join(LABELS[:4]),
                "--head-file",
                str(head),
                "--ways",
                "2",
                "--shots",
                "3",
                "--queries",
                "5",
                "--episodes",
                "4",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["head"] == "matching" and out["ways"] == 2 and out["accuracy"] > 0.6


def test_bad_requests_get_messages(tree, tmp_path, capsys):
    assert main(["evaluate", str(tree), "--ways", "7", "--episodes", "1"]) == 2
    assert "lower --ways, --shots or --queries (its labels have" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "none"), "--episodes", "1"]) == 2
    assert "No such folder" in capsys.readouterr().err
    assert main(["evaluate", str(tree), "--head", "nope", "--episodes", "1"]) == 2
    assert "choose one of" in capsys.readouterr().err
    assert main(["evaluate", str(tree), "--param", "colour=blue", "--episodes", "1"]) == 2
    assert "Bad parameters for the prototype head" in capsys.readouterr().err


def test_duplicate_images_are_kept_once(sota, tmp_path):
    from fastvg.experiments.datasets import load_imagefolder

    (tmp_path / "cup").mkdir()
    for i in (13, 14, 18):
        (tmp_path / "cup" / f"c{i}.png").symlink_to(sota_path("cup", i))
    data = load_imagefolder(tmp_path)
    assert [p.name for p in data.paths["cup"]] == ["c13.png", "c14.png"] and len(data.features["cup"]) == 2
    assert [p.name for p in data.duplicates] == ["c18.png"]


@pytest.fixture()
def generated(tmp_path):
    """A tree of generated pictures: 4 labels x 8 images (no data needed)."""
    from conftest import generated_tree

    return generated_tree(tmp_path / "gen", {"apple": 8, "banana": 8, "cup": 8, "laptop": 8})


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--head", "foo"], "Unknown head 'foo'"),
        (["--ways", "0"], "--ways must be at least 1"),
        (["--shots", "0"], "--shots must be at least 1"),
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--queries", "0"], "--queries must be at least 1"),
        (["--encoder", "vgg16"], "Unknown encoder 'vgg16'"),
        (["--ways", "5"], "5-way 5-shot with 2 queries needs 5 labels"),
        (["--labels", "apple,zebra"], "no label(s) zebra"),
        (["--param", "nonsense=1"], "Bad parameters for the prototype head"),
    ],
)
def test_bad_arguments_are_refused_before_any_encoding(generated, monkeypatch, capsys, argv, message):
    import fastvg.experiments.datasets as datasets

    def never(*a, **k):
        raise AssertionError("encoded before the arguments were checked")

    monkeypatch.setattr(datasets, "load_imagefolder", never)
    monkeypatch.setattr(datasets, "encode_files", never)
    assert main(["evaluate", str(generated), "--shots", "5", "--queries", "2", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "argv,message",
    [
        (["calibration", "--taught", "0"], "--taught takes numbers of at least 1"),
        (["calibration", "--ways", "0"], "--ways must be at least 1"),
        (
            [
                "train-episodic",
                "--out",
                "x.npz",
                "--head",
                "prototype",
                "--ways",
                "3",
                "--shots",
                "2",
                "--queries",
                "2",
            ],
            "nothing to meta-train",
        ),
        (["train-episodic", "--out", "x.npz", "--episodes", "0"], "--episodes must be at least 1"),
    ],
)
def test_other_commands_check_arguments_first(generated, monkeypatch, capsys, argv, message):
    import fastvg.experiments.datasets as datasets

    monkeypatch.setattr(datasets, "encode_files", lambda *a, **k: (_ for _ in ()).throw(AssertionError("encoded")))
    assert main([argv[0], str(generated), *argv[1:]]) == 2
    assert message in capsys.readouterr().err


def test_unusable_images_are_skipped_with_a_count(generated, tmp_path, capsys):
    """A real shelf-photo set had one 118 x 15 crop: it is left out and counted, the evaluation goes on."""
    from PIL import Image

    Image.new("RGB", (118, 15), (90, 90, 90)).save(generated / "cup" / "sliver.png")
    (generated / "banana" / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    rc = main(
        [
            "evaluate",
            str(generated),
            "--ways",
            "3",
            "--shots",
            "2",
            "--queries",
            "3",
            "--episodes",
            "3",
            "--cache",
            str(tmp_path / "cache"),
            "--json",
        ]
    )
    assert rc == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["unusable_images"] == 2
    assert "skipped 2 unusable images" in err and "broken.png is not a readable image" in err
    assert len(err.strip().splitlines()) == 1


def test_unusable_images_still_refused_where_asked(generated, encoder, tmp_path):
    from PIL import Image

    from fastvg.errors import InvalidImageError
    from fastvg.vision.cache import encode_files

    Image.new("RGB", (118, 15)).save(tmp_path / "sliver.png")
    paths = [generated / "cup" / "cup0.png", tmp_path / "sliver.png", generated / "cup" / "cup1.png"]
    with pytest.raises(InvalidImageError, match="16 x 16"):
        encode_files(encoder, paths)
    skipped: list = []
    feats = encode_files(encoder, paths, unusable=skipped)
    assert feats.shape == (2, encoder.dim) and [p for p, _ in skipped] == [tmp_path / "sliver.png"]
    np.testing.assert_allclose(feats, encode_files(encoder, [paths[0], paths[2]]), atol=1e-5)
