"""The learned model as one ONNX file: encoder, prototypes and confidence, runnable without fastvg.

    from fastvg.export import export_model
    bundle = export_model(agent)           # ModelBundle: .onnx bytes, .labels, .tiers
    bundle.write("model.zip")              # model.onnx + labels.txt + run_model.py + README.txt

The graph takes ``image``: uint8 (N, S, S, 3) RGB frames already resized to
the encoder's input size S (224 for EfficientNet-Lite0; fastvg resizes with
Pillow's bilinear filter, no crop) and gives ``scores`` (N, labels): the
confidence of each learned label (the memory's confidence model over the
head's scores, fastvg.fewshot.calibration), columns in the order of the
labels, the numbers ``fastvg`` recognises with; ``head_scores``, the head's
scores before that model; and ``features`` (N, dim), the encoder's. Every
export is checked on stored frames: head scores within EXPORT_TOLERANCE (1e-4)
of the agent's head, confidences within CONFIDENCE_TOLERANCE (see there). The
labels, the memory's tier bounds and the input size are also in the file's
metadata (``onnx.load(path).metadata_props``).

Supported: EfficientNet-Lite encoders with the ``prototype`` head (the default), in memories that
recognise whole frames (the frame view, fastvg.fewshot.views; the object views need region proposals).
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fastvg.config import DEFAULT_ENCODER
from fastvg.errors import FastvgError

if TYPE_CHECKING:
    import onnx

    from fastvg.agent import Agent

#: Largest difference an export's head scores may show from the agent's head on its check frames.
EXPORT_TOLERANCE = 1e-4
#: ... and its confidences from the agent's: the same bound (measured with the calibration of this
#: commit: 4 memories of 3 to 20 SOTA labels x 2 to 5 examples, 45 frames each including never-taught
#: labels and noise, at most 2.3e-5).
CONFIDENCE_TOLERANCE = 1e-4
#: The file names inside a model bundle (zip or folder).
MODEL_FILE, LABELS_FILE, EXAMPLE_FILE, README_FILE = "model.onnx", "labels.txt", "run_model.py", "README.txt"


@dataclass(frozen=True)
class ModelBundle:
    """An exported model: the ONNX bytes, its labels (column order of ``scores``), tier bounds, input size."""

    onnx: bytes
    labels: tuple[str, ...]
    tiers: dict[str, float | None]
    input_size: int
    encoder: str
    head: str
    checked_error: float = field(default=0.0)

    def files(self) -> dict[str, bytes]:
        """The bundle's files by name: the model, its labels (one a line), a runnable example and a README."""
        return {
            MODEL_FILE: self.onnx,
            LABELS_FILE: ("\n".join(self.labels) + "\n").encode(),
            EXAMPLE_FILE: example_script(self).encode(),
            README_FILE: readme(self).encode(),
        }

    def zip_bytes(self) -> bytes:
        """The bundle as one zip (what the page's "Export model" and GET /api/model/export give)."""
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in self.files().items():
                z.writestr(name, data)
        return buf.getvalue()

    def write(self, out: str | Path) -> list[Path]:
        """Write the bundle: a .zip, a .onnx file (labels in its metadata) or a folder of the files."""
        path = Path(out)
        if path.suffix.lower() == ".zip":
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(self.zip_bytes())
            return [path]
        if path.suffix.lower() == ".onnx":
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(self.onnx)
            return [path]
        path.mkdir(parents=True, exist_ok=True)
        written = []
        for name, data in self.files().items():
            (path / name).write_bytes(data)
            written.append(path / name)
        return written


def export_model(agent: Agent) -> ModelBundle:
    """The agent's learned model as one ONNX graph, checked against the agent's own scores.

    Raises FastvgError when nothing is learned yet, the encoder or head has no export, or the memory
    recognises in an object view (fastvg.fewshot.views).
    """
    import onnx

    view = getattr(getattr(agent.model, "view", None), "view", "frame")
    if view != "frame":
        raise FastvgError(
            f"This memory recognises its objects in the {view} view (the central object's crop, "
            "docs/fewshot.md), which needs region proposals the ONNX graph does not run: the export "
            "supports memories that recognise whole frames."
        )
    spec = getattr(agent.encoder, "spec", None)
    # the ONNX graph an ONNX Runtime encoder runs (float or int8); a torch encoder of a spec exports the float one
    model_path = getattr(agent.encoder, "model_path", None)
    if spec is None or (model_path is None and getattr(agent.encoder, "name", None) != getattr(spec, "name", None)):
        raise FastvgError(
            f"The model export supports the EfficientNet-Lite encoders without -flip or -sqrt; this memory uses "
            f"{agent.encoder.name}. Serve it with --encoder {DEFAULT_ENCODER} (the default)."
        )
    from fastvg.vision.onnx_backend import ensure_onnx_model

    encoder_graph = onnx.load(str(model_path if model_path is not None else ensure_onnx_model(spec)))
    head = agent.model.head
    head_arrays = None if head is None else _prototype_arrays(head)
    if head_arrays is None:
        raise FastvgError(
            f"Nothing is learned yet, so there is no model to export: teach a label "
            f"{agent.settings.dialogue.learn_threshold} examples first."
        )
    confidence = _confidence_of(agent)
    d = agent.settings.dialogue
    tiers: dict[str, float | None] = {"sure": float(d.sure), "likely": float(d.likely), "unsure": float(d.unsure)}
    if confidence is not None:  # the memory's own tier bounds (None: a tier that is closed)
        tiers = {t: confidence.get(f"{t}_at") for t in ("sure", "likely", "unsure")}
    model = _build(encoder_graph, head_arrays, spec.input_size, tiers, agent, confidence)
    data = model.SerializeToString()
    error = _check(data, agent, spec.input_size)
    return ModelBundle(data, head_arrays.labels, tiers, spec.input_size, agent.encoder.name, agent.settings.head, error)


def _confidence_of(agent: Agent) -> dict[str, Any] | None:
    """The memory's confidence model as a dict (weights, bias, tier bounds), when the agent answers with one."""
    model = getattr(agent.model, "confidence", None)
    if model is None or not getattr(agent.settings.dialogue, "calibrated", False):
        return None
    return dict(model.as_dict())


@dataclass(frozen=True)
class _PrototypeArrays:
    labels: tuple[str, ...]
    mean: np.ndarray  # (dim,) centring mean
    centred: np.ndarray  # (k, dim) unit centred prototypes, columns (labels) in classes_ order
    raw: np.ndarray  # (k, dim) unit raw prototypes, same order
    scale: float
    none_cosine: float | None
    none_slope: float
    gate_candidates: int | None


def _prototype_arrays(head: object) -> _PrototypeArrays:
    from fastvg.fewshot.prototypes import PrototypeHead

    if type(head) is not PrototypeHead:
        raise FastvgError(
            f"The model export supports the prototype head; this memory's head is "
            f"{getattr(head, 'name', type(head).__name__)}. Serve it with --head prototype."
        )
    # copies, taken at once: the agent may update the head in place afterwards (the check below would see it)
    centred, raw = head.class_prototypes_
    return _PrototypeArrays(
        tuple(str(c) for c in head.classes_),
        np.array(head.mean_, dtype=np.float32),
        np.array(centred, dtype=np.float32),
        np.array(raw, dtype=np.float32),
        float(head.scale_),
        None if head.none_cosine is None else float(head.none_cosine),
        float(head.none_slope),
        head.gate_candidates,
    )


def _build(
    encoder: onnx.ModelProto,
    h: _PrototypeArrays,
    size: int,
    tiers: dict[str, float | None],
    agent: Agent,
    confidence: dict[str, Any] | None = None,
) -> onnx.ModelProto:
    """The encoder graph with preprocessing in front and the prototype head (scores) behind it."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    g = encoder.graph
    enc_in, enc_out = g.input[0].name, g.output[0].name
    dim = h.mean.shape[0]
    k = len(h.labels)

    def const(name: str, value: np.ndarray) -> str:
        g.initializer.append(numpy_helper.from_array(value, name))
        return name

    nodes: list[onnx.NodeProto] = []

    def node(op: str, inputs: list[str], output: str, **attrs: Any) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=f"fastvg_{output}", **attrs))
        return output

    # preprocessing: uint8 NHWC -> (x - 127) / 128, NCHW (fastvg.vision.encoders.efficientnet_lite_input)
    pre: list[onnx.NodeProto] = []
    for op, ins, out, attrs in (
        ("Cast", ["image"], "fastvg_x", {"to": TensorProto.FLOAT}),
        ("Sub", ["fastvg_x", const("fastvg_127", np.array(127.0, np.float32))], "fastvg_x0", {}),
        ("Div", ["fastvg_x0", const("fastvg_128", np.array(128.0, np.float32))], "fastvg_x1", {}),
        ("Transpose", ["fastvg_x1"], enc_in, {"perm": [0, 3, 1, 2]}),
    ):
        pre.append(helper.make_node(op, ins, [out], name=f"fastvg_pre_{out}", **attrs))

    axis1 = const("fastvg_axis1", np.array([1], np.int64))
    eps = const("fastvg_eps", np.array(1e-12, np.float32))

    def unit(x: str, tag: str) -> str:
        sq = node("Mul", [x, x], f"fastvg_{tag}_sq")
        norm = node("Sqrt", [node("ReduceSum", [sq, axis1], f"fastvg_{tag}_ss", keepdims=1)], f"fastvg_{tag}_n")
        return node("Div", [x, node("Max", [norm, eps], f"fastvg_{tag}_nm")], f"fastvg_{tag}_unit")

    # closed set: softmax(scale x cosine of the centred query with each centred prototype)
    centred = node("Sub", [enc_out, const("fastvg_mean", h.mean.reshape(1, dim))], "fastvg_centred")
    cos = node(
        "MatMul", [unit(centred, "c"), const("fastvg_protos_t", np.ascontiguousarray(h.centred.T))], "fastvg_cos"
    )
    closed = node(
        "Softmax",
        [node("Mul", [cos, const("fastvg_scale", np.array(h.scale, np.float32))], "fastvg_logits")],
        "fastvg_closed",
        axis=1,
    )
    # open-set gate: sigmoid(slope x (best raw cosine - none_cosine)), best among the gate's candidates
    if h.none_cosine is None:
        node("Identity", [closed], "head_scores")
    else:
        raw = node(
            "MatMul", [unit(enc_out, "r"), const("fastvg_raw_t", np.ascontiguousarray(h.raw.T))], "fastvg_raw_cos"
        )
        if h.gate_candidates is not None and k > h.gate_candidates:
            nodes.append(
                helper.make_node(
                    "TopK",
                    [cos, const("fastvg_top", np.array([h.gate_candidates], np.int64))],
                    ["fastvg_top_v", "fastvg_top_i"],
                    name="fastvg_topk",
                    axis=1,
                )
            )
            raw = node("GatherElements", [raw, "fastvg_top_i"], "fastvg_raw_cand", axis=1)
        best = node("ReduceMax", [raw], "fastvg_best", axes=[1], keepdims=1)
        shifted = node("Sub", [best, const("fastvg_none", np.array(h.none_cosine, np.float32))], "fastvg_shift")
        gate = node(
            "Sigmoid",
            [node("Mul", [shifted, const("fastvg_slope", np.array(h.none_slope, np.float32))], "fastvg_gate_in")],
            "fastvg_gate",
        )
        node("Mul", [closed, gate], "head_scores")
    # the memory's confidence model over the head's scores, when it has one (what the agent answers with)
    if confidence is not None and confidence.get("weights") is not None:
        _confidence_nodes(node, const, nodes, "head_scores", k, confidence)
    else:
        node("Identity", ["head_scores"], "scores")

    old_nodes = list(g.node)
    del g.node[:]
    g.node.extend(pre + old_nodes + nodes)
    del g.input[:]
    g.input.append(helper.make_tensor_value_info("image", TensorProto.UINT8, ["batch", size, size, 3]))
    del g.output[:]
    g.output.extend(
        [
            helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["batch", k]),
            helper.make_tensor_value_info(enc_out, TensorProto.FLOAT, ["batch", dim]),
            helper.make_tensor_value_info("head_scores", TensorProto.FLOAT, ["batch", k]),
        ]
    )
    if enc_out != "features":
        g.output[1].name = enc_out
    g.name = "fastvg"
    meta = {
        "labels": json.dumps(list(h.labels)),
        "tiers": json.dumps(tiers),
        "input_size": str(size),
        "input": f"image: uint8 (N, {size}, {size}, 3) RGB, resized with a bilinear filter, no crop",
        "outputs": "scores: (N, labels) confidence per label, columns in the order of labels; "
        f"{enc_out}: (N, {dim}) encoder features; head_scores: (N, labels) the head's scores "
        "before the memory's confidence model",
        "encoder": agent.encoder.name,
        "head": agent.settings.head,
    }
    del encoder.metadata_props[:]
    for key, value in meta.items():
        encoder.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    encoder.producer_name = "fastvg"
    onnx.checker.check_model(encoder)
    return encoder


def _confidence_nodes(node: Any, const: Any, nodes: list, proba: str, k: int, model: dict[str, Any]) -> None:
    """scores = sigmoid(w . evidence + b) per label: fastvg.fewshot.calibration's confidence of a head's scores.

    evidence per label: the margin log p - log p_rival (the best label's rival is the second best),
    the logit of the row's sum, and log(p / row sum), clipped as calibration.evidence clips them.
    In double precision, as calibration computes it (1 - row sum cancels in float32).
    """
    from onnx import TensorProto, helper

    clip, eps = float(model.get("clip", 20.0)), float(model.get("eps", 1e-30))
    w = [float(v) for v in model["weights"]]
    f = lambda name, v: const(name, np.array(v, np.float64))  # noqa: E731
    proba = node("Cast", [proba], "fastvg_c_p64", to=TensorProto.DOUBLE)
    logp = node("Log", [node("Max", [proba, f("fastvg_c_eps", eps)], "fastvg_c_p")], "fastvg_c_logp")
    axis1 = "fastvg_axis1"
    total = node(
        "Clip",
        [
            node("ReduceSum", [proba, axis1], "fastvg_c_sum", keepdims=1),
            f("fastvg_c_eps2", eps),
            f("fastvg_c_one", 1.0),
        ],
        "fastvg_c_total",
    )
    log_total = node("Log", [total], "fastvg_c_log_total")
    if k >= 2:
        nodes.append(
            helper.make_node(
                "TopK",
                [logp, const("fastvg_c_two", np.array([2], np.int64))],
                ["fastvg_c_top2", "fastvg_c_top2_i"],
                name="fastvg_c_topk",
                axis=1,
            )
        )
        starts = {"best": 0, "second": 1}
        parts = {}
        for name, start in starts.items():
            parts[name] = node(
                "Slice",
                [
                    "fastvg_c_top2",
                    const(f"fastvg_c_{name}_s", np.array([start], np.int64)),
                    const(f"fastvg_c_{name}_e", np.array([start + 1], np.int64)),
                    axis1,
                ],
                f"fastvg_c_{name}",
            )
        is_best = node("GreaterOrEqual", [logp, parts["best"]], "fastvg_c_is_best")
        rival = node("Where", [is_best, parts["second"], parts["best"]], "fastvg_c_rival")
        margin = node("Sub", [logp, rival], "fastvg_c_margin_raw")
    else:
        margin = node(
            "Add",
            [node("Mul", [logp, f("fastvg_c_zero", 0.0)], "fastvg_c_z"), f("fastvg_c_clipv", clip)],
            "fastvg_c_margin_raw",
        )
    margin = node("Clip", [margin, f("fastvg_c_lo", -clip), f("fastvg_c_hi", clip)], "fastvg_c_margin")
    rest = node(
        "Log",
        [
            node(
                "Max",
                [node("Sub", [f("fastvg_c_one2", 1.0), total], "fastvg_c_rest0"), f("fastvg_c_eps3", eps)],
                "fastvg_c_rest1",
            )
        ],
        "fastvg_c_log_rest",
    )
    gate = node(
        "Clip",
        [node("Sub", [log_total, rest], "fastvg_c_gate_raw"), f("fastvg_c_lo2", -clip), f("fastvg_c_hi2", clip)],
        "fastvg_c_gate",
    )
    closed = node(
        "Clip",
        [node("Sub", [logp, log_total], "fastvg_c_closed_raw"), f("fastvg_c_lo3", -2 * clip), f("fastvg_c_zero2", 0.0)],
        "fastvg_c_closed",
    )
    z = node(
        "Add",
        [
            node(
                "Add",
                [
                    node("Mul", [margin, f("fastvg_c_w0", w[0])], "fastvg_c_t0"),
                    node("Mul", [gate, f("fastvg_c_w1", w[1])], "fastvg_c_t1"),
                ],
                "fastvg_c_t01",
            ),
            node("Mul", [closed, f("fastvg_c_w2", w[2])], "fastvg_c_t2"),
        ],
        "fastvg_c_t012",
    )
    conf = node("Sigmoid", [node("Add", [z, f("fastvg_c_b", float(model["bias"]))], "fastvg_c_zb")], "fastvg_c_conf")
    node("Cast", [conf], "scores", to=TensorProto.FLOAT)


def _check(data: bytes, agent: Agent, size: int) -> float:
    """Largest difference between the graph's scores and the agent's on some stored frames; refuse above tolerance."""
    import onnxruntime as ort

    from fastvg.vision.preprocess import resize_square

    frames = []
    for label in list(agent.memory.labels())[:8]:
        ex = agent.memory.examples(label)[0]
        frames.append(resize_square(agent.memory.load_image(ex), size))
    rng = np.random.default_rng(0)
    frames.append(rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    got, head = session.run(["scores", "head_scores"], {"image": np.stack(frames)})
    want = np.stack([_scores_row(agent, f) for f in frames])
    head_error = float(np.max(np.abs(head - agent.model.predict_proba(agent.encoder.encode(frames)))))
    error = float(np.max(np.abs(got - want)))
    if not (head_error <= EXPORT_TOLERANCE and error <= CONFIDENCE_TOLERANCE):
        raise FastvgError(
            f"The exported model differs from the agent by {head_error:.1e} (head scores, limit "
            f"{EXPORT_TOLERANCE:g}) and {error:.1e} (confidences, limit {CONFIDENCE_TOLERANCE:g}); "
            "it was not written. Please report this."
        )
    return error


def _scores_row(agent: Agent, frame: np.ndarray) -> np.ndarray:
    """The agent's scores of a frame as one row in label (classes_) order."""
    preds = {p.label: p.score for p in agent.recognise(frame)}
    labels = agent.model.classes
    return np.array([preds[lbl] for lbl in labels], dtype=np.float32)


def example_script(bundle: ModelBundle) -> str:
    """A short standalone script that runs the exported model with onnxruntime on image files."""
    return f'''"""Run the model fastvg exported: python {EXAMPLE_FILE} photo.jpg [more.jpg ...]

Needs: pip install onnxruntime numpy pillow
"""
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
from PIL import Image

HERE = Path(__file__).resolve().parent
SIZE = {bundle.input_size}
TIERS = {bundle.tiers!r}  # lowest score of each wording (None: never used in this memory)
WORDS = {{"sure": "this is", "likely": "I think this is", "unsure": "not sure, is this"}}
labels = (HERE / "{LABELS_FILE}").read_text(encoding="utf-8").splitlines()
session = ort.InferenceSession(str(HERE / "{MODEL_FILE}"), providers=["CPUExecutionProvider"])

for name in sys.argv[1:]:
    rgb = Image.open(name).convert("RGB").resize((SIZE, SIZE), Image.Resampling.BILINEAR)
    scores = session.run(["scores"], {{"image": np.asarray(rgb, dtype=np.uint8)[None]}})[0][0]
    best = int(np.argmax(scores))
    score = float(scores[best])
    tier = next((t for t in ("sure", "likely", "unsure") if TIERS[t] is not None and score >= TIERS[t]), None)
    if tier is None:
        print(f"{{name}}: don't know (best guess {{labels[best]}} {{score:.2f}})")
    else:
        print(f"{{name}}: {{labels[best].replace('_', ' ')}} {{score:.2f}} ({{WORDS[tier]}})")
'''


def readme(bundle: ModelBundle) -> str:
    """What the bundle holds and how to use it."""
    return (
        f"A model exported by fastvg ({bundle.encoder} + {bundle.head} head), {len(bundle.labels)} labels.\n\n"
        f"{MODEL_FILE}: one ONNX graph. Input 'image': uint8 (N, {bundle.input_size}, {bundle.input_size}, 3) "
        "RGB, resized with a bilinear filter (no crop). Output 'scores': (N, labels) confidence per label, "
        f"columns in the order of {LABELS_FILE}; 'features': the encoder's features.\n"
        f"{LABELS_FILE}: the labels, one a line.\n"
        f"{EXAMPLE_FILE}: python {EXAMPLE_FILE} photo.jpg (needs onnxruntime, numpy, pillow).\n\n"
        "Wording of the answers by confidence: "
        + ", ".join(f"{t} >= {b:g}" if b is not None else f"{t} never" for t, b in bundle.tiers.items())
        + ', else "don\'t know".\n'
    )
