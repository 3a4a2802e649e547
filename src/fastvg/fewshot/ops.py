"""Array math shared by the few-shot heads: input checks, normalisation, class sums and means, the open-set parts.

One home for it, so a head module imports its math from here and never from
another head's module. NumPy only (no torch).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: Rows of a matrix from which dot_rows splits a product over two threads. numpy's BLAS runs one thread in
#: fastvg (fastvg/__init__.py: a second one only waits for a core in small products), but a frame against
#: 10,000 prototypes reads 51 MB, which two cores read faster than one: 1.4 ms against 2.0 ms for one thread,
#: 0.9 ms for BLAS's own two, on the idle 2-core machine (docs/speed.md).
SPLIT_ROWS = 4096
_TWO_CORES = (os.cpu_count() or 1) >= 2
_split_pool: ThreadPoolExecutor | None = None
_split_lock = threading.Lock()


def _pool() -> ThreadPoolExecutor:
    global _split_pool
    with _split_lock:
        if _split_pool is None:
            _split_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fastvg-dot")
        return _split_pool


def dot_rows(q: np.ndarray, m: np.ndarray) -> np.ndarray:
    """q @ m.T, the rows of a large m split over two threads (each product releases the GIL)."""
    if m.shape[0] < SPLIT_ROWS or not _TWO_CORES:
        return q @ m.T
    half = m.shape[0] // 2
    second = _pool().submit(np.matmul, q, m[half:].T)
    first = q @ m[:half].T
    return np.concatenate([first, second.result()], axis=1)


def check_fit_input(features: np.ndarray, labels: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate fit() input; return float32 features, the sorted classes and each row's class index."""
    x = np.asarray(features, dtype=np.float32)
    if x.ndim != 2:
        raise ValueError(f"features must be (n, dim), got shape {x.shape}")
    y = np.asarray(list(labels))
    if y.shape[0] != x.shape[0]:
        raise ValueError(f"{x.shape[0]} feature rows but {y.shape[0]} labels")
    if x.shape[0] == 0:
        raise ValueError("cannot fit a head on an empty support set")
    classes, index = np.unique(y, return_inverse=True)
    return x, classes, index.astype(np.int64)


def one_hot(index: np.ndarray, n_classes: int) -> np.ndarray:
    """(n, n_classes) float32 one-hot matrix of class indices."""
    out = np.zeros((index.shape[0], n_classes), dtype=np.float32)
    out[np.arange(index.shape[0]), index] = 1.0
    return out


def open_set_proba(logits: np.ndarray, none_logit: float | None) -> np.ndarray:
    """Softmax over the labels plus an implicit "none of these" column, which is then dropped.

    logits: (n, n_classes). With none_logit None this is a plain softmax (rows
    sum to one); otherwise each row sums to 1 - P(none), so a single learned
    label is no longer certain of everything.
    """
    z = np.asarray(logits, dtype=np.float64)
    if none_logit is None:
        top = z.max(axis=1, keepdims=True)
        e = np.exp(z - top)
        return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
    top = np.maximum(z.max(axis=1, keepdims=True), none_logit)
    e = np.exp(z - top)
    rest = np.exp(none_logit - top)
    return (e / (e.sum(axis=1, keepdims=True) + rest)).astype(np.float32)


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    x = np.asarray(x)
    if x.ndim == 2 and x.dtype == np.float32:
        # einsum: no (n, dim) temporary of squares, which matters at 50,000 x 1280
        norm = np.sqrt(np.einsum("ij,ij->i", x, x))[:, None]
    else:
        norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.maximum(norm, 1e-12)


def weighted_class_sums(
    x: np.ndarray, index: np.ndarray, n_classes: int, weights: np.ndarray, chunk: int = 128
) -> np.ndarray:
    """(m, n_classes, dim) sums, over the rows of each class, of the rows scaled by each of m weight vectors.

    weights: (m, n). One pass over x in chunks of rows sorted by class, each
    chunk gathered (a few MB, so it stays in cache). A chunk with several rows
    per class is reduced by one small matrix product (class-by-row weights
    times rows: BLAS, both cores); a chunk of mostly single rows is scattered
    rank by rank. No (n_classes, n) one-hot matrix (2 GB and a 1.3 TFLOP
    product at 10,000 labels x 5 examples) and no full-size temporaries.
    """
    weights = np.asarray(weights, dtype=np.float32).reshape(-1, x.shape[0])
    m = weights.shape[0]
    out = np.zeros((m, n_classes, x.shape[1]), dtype=np.float32)
    order = np.argsort(index, kind="stable")
    in_order = bool(np.all(order == np.arange(order.shape[0])))  # rows already grouped: slices, no gather
    for start in range(0, order.shape[0], chunk):
        rows = order[start : start + chunk]
        block = x[start : start + chunk] if in_order else x[rows]
        idx, w = index[rows], weights[:, rows]
        starts = np.flatnonzero(np.concatenate([[True], idx[1:] != idx[:-1]]))
        lengths = np.diff(np.append(starts, idx.shape[0]))
        # no class repeats among the segments of one chunk, so each fancy += below adds once per class
        if 2 * starts.shape[0] <= idx.shape[0]:
            seg = np.zeros((m, starts.shape[0], idx.shape[0]), dtype=np.float32)
            seg[:, np.repeat(np.arange(starts.shape[0]), lengths), np.arange(idx.shape[0])] = w
            out[:, idx[starts]] += (seg.reshape(-1, idx.shape[0]) @ block).reshape(m, starts.shape[0], -1)
        else:
            for rank in range(int(lengths.max())):
                at = starts[lengths > rank] + rank
                out[:, idx[at]] += w[:, at, None] * block[at]
    return out


def class_means(x: np.ndarray, index: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, dim) mean of the rows of each class index."""
    counts = np.bincount(index, minlength=n_classes)
    sums = weighted_class_sums(x, index, n_classes, np.ones((1, x.shape[0]), dtype=np.float32))[0]
    return sums / np.maximum(counts, 1).astype(np.float32)[:, None]


def row_norms(x: np.ndarray, mean: np.ndarray, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """(|x_i|, |x_i - mean|) for every row, in one chunked pass (no (n, dim) temporary)."""
    raw = np.empty(x.shape[0], dtype=np.float32)
    centred = np.empty(x.shape[0], dtype=np.float32)
    for start in range(0, x.shape[0], chunk):
        block = x[start : start + chunk]
        raw[start : start + chunk] = np.sqrt(np.vecdot(block, block))
        d = block - mean
        centred[start : start + chunk] = np.sqrt(np.vecdot(d, d))
    return raw, centred


def open_set_gate(raw_cosine: np.ndarray, none_cosine: float | None, none_slope: float) -> np.ndarray:
    """(n, 1) probability that a query is one of the learned labels, from its best uncentred cosine."""
    if none_cosine is None:
        return np.ones((raw_cosine.shape[0], 1), dtype=np.float32)
    best = raw_cosine.max(axis=1, keepdims=True)
    return (1.0 / (1.0 + np.exp(-none_slope * (best - none_cosine)))).astype(np.float32)
