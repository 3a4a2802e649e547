"""n-way k-shot episodes drawn from features grouped by label.

An episode picks ``ways`` labels, then for each label ``shots`` support items
and ``queries`` query items, all without replacement, so a query is never in
the support set. Everything is drawn from one numpy Generator, so a seed fixes
the whole sequence of episodes.

Two protocols:

- ``standard``: support and queries drawn afresh from every label's items in
  each episode.
- ``thesis`` (SPEC Experiment 3): each label's items are split once, with the
  seed, into a fixed query pool (``queries`` items, 10 on SOTA) and the rest;
  every episode's support is drawn from the rest and its queries are the whole
  pool of each chosen label. A label with fewer than shots + queries items
  (SOTA's cup, once its duplicate picture is dropped, has 19) keeps
  ``shots`` items for the support and gets the rest as queries.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sized
from dataclasses import dataclass

import numpy as np

from fastvg.errors import FastvgError

PROTOCOLS = ("standard", "thesis")


@dataclass(frozen=True)
class Episode:
    """One n-way k-shot task.

    support / query: (n, dim) features; support_labels / query_labels: their
    labels; support_ids / query_ids: (label, index within the label) of every
    row, so callers can check that no query is in the support set.
    """

    support: np.ndarray
    support_labels: list[str]
    query: np.ndarray
    query_labels: list[str]
    support_ids: list[tuple[str, int]]
    query_ids: list[tuple[str, int]]

    @property
    def labels(self) -> list[str]:
        """The episode's labels, sorted."""
        return sorted(set(self.support_labels))


def check_episode_size(
    features_by_label: Mapping[str, Sized], ways: int, shots: int, queries: int, min_queries: int | None = None
) -> None:
    """FastvgError unless there are ``ways`` labels with at least shots + min_queries items each.

    features_by_label: anything sized per label (feature rows, or image paths before encoding).

    min_queries defaults to queries.
    """
    if ways < 1 or shots < 1 or queries < 1:
        raise FastvgError("--ways, --shots and --queries must each be at least 1.")
    least = queries if min_queries is None else min_queries
    need = shots + least
    big = [lbl for lbl, x in features_by_label.items() if len(x) >= need]
    if len(big) < ways:
        # what the set can give: as many ways at these shots, or as many shots at these ways
        sizes = sorted((len(x) for x in features_by_label.values()), reverse=True) or [0]
        fixes = [f"--ways {len(big)}"] if len(big) >= 1 else []
        if ways <= len(sizes) and sizes[ways - 1] - least >= 1:
            fixes.append(f"--shots {sizes[ways - 1] - least}")
        if ways <= len(sizes) and min_queries is None and sizes[ways - 1] - shots >= 1:
            fixes.append(f"--queries {sizes[ways - 1] - shots}")
        fix = (
            f"use {' or '.join(fixes)} (or fewer)"
            if fixes
            else f"lower --ways, --shots or --queries (its labels have {sizes[-1]} to {sizes[0]} images)"
        )
        raise FastvgError(
            f"{ways}-way {shots}-shot with {queries} queries needs {ways} labels with at least {need} images; "
            f"this data set has {len(big)} such labels of {len(features_by_label)}: {fix}."
        )


class EpisodeSampler:
    """Draws episodes from ``features_by_label`` (label -> (n_items, dim) array).

    Only labels with at least shots + queries items take part (thesis
    protocol: shots + 1). Iterate with
    :meth:`episodes` or draw one with :meth:`sample`.
    """

    def __init__(
        self,
        features_by_label: Mapping[str, np.ndarray],
        ways: int,
        shots: int,
        queries: int,
        seed: int = 0,
        protocol: str = "standard",
    ) -> None:
        if protocol not in PROTOCOLS:
            raise FastvgError(f"Unknown protocol {protocol!r}; choose one of: {', '.join(PROTOCOLS)}.")
        least = 1 if protocol == "thesis" else queries
        check_episode_size(features_by_label, ways, shots, queries, least)
        self.features = {
            lbl: np.asarray(x, dtype=np.float32) for lbl, x in features_by_label.items() if len(x) >= shots + least
        }
        self.labels = sorted(self.features)
        self.ways, self.shots, self.queries = ways, shots, queries
        self.protocol = protocol
        self.rng = np.random.default_rng(seed)
        self.query_pool: dict[str, np.ndarray] = {}
        if protocol == "thesis":
            for lbl in self.labels:
                order = self.rng.permutation(len(self.features[lbl]))
                self.query_pool[lbl] = np.sort(order[: min(queries, len(order) - shots)])

    @property
    def queries_per_label(self) -> dict[str, int]:
        """label -> the queries each episode takes of it, for every label that takes part (the others have
        too few items): ``queries`` in the standard protocol, the size of its fixed pool in the thesis one."""
        if self.protocol == "thesis":
            return {lbl: len(pool) for lbl, pool in self.query_pool.items()}
        return dict.fromkeys(self.labels, self.queries)

    def sample(self) -> Episode:
        """The next episode."""
        chosen = sorted(self.rng.choice(len(self.labels), size=self.ways, replace=False))
        s_x, s_y, q_x, q_y, s_ids, q_ids = [], [], [], [], [], []
        for c in chosen:
            lbl = self.labels[c]
            items = self.features[lbl]
            if self.protocol == "thesis":
                pool = self.query_pool[lbl]
                rest = np.setdiff1d(np.arange(len(items)), pool)
                support = self.rng.choice(rest, size=self.shots, replace=False)
                query = pool
            else:
                order = self.rng.permutation(len(items))
                support, query = order[: self.shots], order[self.shots : self.shots + self.queries]
            s_x.append(items[support])
            q_x.append(items[query])
            s_y += [lbl] * len(support)
            q_y += [lbl] * len(query)
            s_ids += [(lbl, int(i)) for i in support]
            q_ids += [(lbl, int(i)) for i in query]
        return Episode(np.concatenate(s_x), s_y, np.concatenate(q_x), q_y, s_ids, q_ids)

    def episodes(self, n: int) -> Iterator[Episode]:
        """The next n episodes."""
        for _ in range(n):
            yield self.sample()
