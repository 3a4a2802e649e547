"""`fastvg simulate`: the protocol's order, the tutor's answers and the JSON keys, on a small generated tree."""

import itertools
import json
from collections import Counter

import numpy as np
import pytest
from PIL import Image

from fastvg.cli import main
from fastvg.experiments.simulate import schedule, simulate, tutor_name

KEYS = {
    "named_right",
    "sure_precision",
    "sure_share",
    "novel_named_sure",
    "novel_admitted",
    "tutor_words_per_turn",
    "ms_per_turn",
}
COLOURS = {
    "tomato": (220, 40, 30),
    "lime": (60, 210, 50),
    "sky": (60, 120, 230),
    "lemon": (230, 220, 40),
    "plum": (120, 40, 140),
    "coal": (30, 30, 30),
}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """Six labels x 8 noisy one-colour images."""
    root = tmp_path_factory.mktemp("colours")
    rng = np.random.default_rng(0)
    for name, rgb in COLOURS.items():
        (root / name).mkdir()
        for i in range(8):
            img = np.clip(np.array(rgb, np.float32) + rng.normal(0, 12, (48, 48, 3)), 0, 255).astype(np.uint8)
            Image.fromarray(img).save(root / name / f"{i}.png")
    return root


@pytest.mark.parametrize("n,t,seed", [(5, 4, 0), (6, 7, 3), (3, 1, 1)])
def test_schedule_follows_the_protocol(n, t, seed):
    objects = [f"o{i}" for i in range(n)]
    turns = schedule(objects, t, np.random.default_rng(seed))
    assert len(turns) == n * t and Counter(turns) == Counter((o, k) for o in objects for k in range(t))
    for o in objects:  # each object's sightings in order, the first one before any other
        assert [k for obj, k in turns if obj == o] == list(range(t))
    firsts = [i for i, (_, k) in enumerate(turns) if k == 0]
    for a, b in itertools.pairwise(firsts):  # after each new object, t - 1 reviews of objects met so far
        assert b - a == t
        met = {obj for obj, _ in turns[: a + 1]}
        assert {obj for obj, _ in turns[a + 1 : b]} <= met


def test_simulation_answers_as_a_tutor_and_reports_every_figure(tree):
    res = simulate(tree, objects=5, turns_per_object=6, seed=0, encoder="colour-histogram")
    assert len(res.turns) == 30 and res.objects == 5
    assert KEYS <= set(res.as_dict())
    seen = set()
    for turn in res.turns:
        assert turn.first == (turn.object not in seen)
        seen.add(turn.object)
        name = tutor_name(turn.object)
        if turn.named == turn.object:
            assert turn.tutor == ("yes",) and turn.right
        elif turn.named is not None:
            assert turn.tutor == ("no", name) and not turn.right
        else:
            assert turn.tier == "unknown" and turn.tutor == (name,)
    assert res.turns[0].tier == "unknown"  # nothing taught yet
    assert res.turns[0].tutor == (res.turns[0].object,)
    words = sum(len(u.split()) for t in res.turns for u in t.tutor) / 30
    assert res.tutor_words_per_turn == pytest.approx(words)
    assert res.named_right == pytest.approx(100 * sum(t.right for t in res.turns) / 30)


def test_simulate_command_prints_json(tree, capsys):
    assert (
        main(
            [
                "simulate",
                str(tree),
                "--objects",
                "4",
                "--turns-per-object",
                "3",
                "--seed",
                "2",
                "--encoder",
                "colour-histogram",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert KEYS <= set(out) and out["objects"] == 4 and out["turns_per_object"] == 3


def test_simulate_refuses_a_tree_too_small(tree, capsys):
    assert main(["simulate", str(tree), "--objects", "7", "--encoder", "colour-histogram"]) != 0
    assert "use --objects 6 --turns-per-object 8 (or fewer)" in capsys.readouterr().err


def test_simulate_leaves_out_damaged_files_and_says_so(tmp_path, capsys):
    """A file that is not an image among a label's photos is replaced by another photo, and reported once."""
    import shutil

    from fastvg.experiments.simulate import choose_frames

    root = tmp_path / "tree"
    rng = np.random.default_rng(0)
    for name, rgb in list(COLOURS.items())[:4]:
        (root / name).mkdir(parents=True)
        for i in range(5):
            img = np.clip(np.array(rgb, np.float32) + rng.normal(0, 12, (48, 48, 3)), 0, 255).astype(np.uint8)
            Image.fromarray(img).save(root / name / f"{i}.png")
        (root / name / "9.jpg").write_bytes(b"\xff\xd8\xff\xe0 damaged")
    unusable: list = []
    chosen = choose_frames(root, 4, 5, np.random.default_rng(1), unusable)
    assert all(len(v) == 5 and all(p.suffix == ".png" for p in v) for v in chosen.values())
    assert unusable and all(p.name == "9.jpg" for p, _ in unusable)
    args = ["simulate", str(root), "--objects", "4", "--turns-per-object", "5", "--encoder", "colour-histogram"]
    assert main([*args, "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["objects"] == 4
    assert "skipped" in captured.err and "9.jpg" in captured.err and "Traceback" not in captured.err
    shutil.rmtree(root / "lime")
    (root / "lime").mkdir()
    (root / "lime" / "0.png").write_bytes(b"broken")
    for i in range(1, 5):
        Image.fromarray(np.zeros((48, 48, 3), np.uint8)).save(root / "lime" / f"{i}.png")
    assert main([*args, "--seed", "0"]) != 0  # lime keeps 4 readable images of the 5 asked
    assert "readable images" in capsys.readouterr().err


def test_choose_frames_draws_as_before_on_a_readable_tree(tree):
    """The readability check draws nothing more from the session's generator when every file reads: a seed's
    session (and the figures docs/fewshot.md gives for it) is the same as before the check."""
    from fastvg.experiments.simulate import choose_frames
    from fastvg.vision.preprocess import list_images

    rng = np.random.default_rng(7)
    chosen = choose_frames(tree, 4, 5, rng)
    ref = np.random.default_rng(7)
    names = sorted(p.name for p in tree.iterdir() if p.is_dir())
    picked = [names[i] for i in sorted(ref.choice(len(names), size=4, replace=False))]
    want = {}
    for name in picked:
        images = list_images(tree / name)
        want[name] = [images[i] for i in ref.choice(len(images), size=5, replace=False)]
    assert chosen == want
    assert rng.integers(1 << 30) == ref.integers(1 << 30)  # the generator is where it was
