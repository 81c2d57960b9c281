"""CBA-I and CBA-II on the paper scenes: sim -> MapBuilder -> classifier (§3.1, Figs. 23-25).

Every sample from 5 on (a full five-sample window) is run through the method's stages
(:mod:`bench.cba_figures`, which also prints the full tables); each cluster is attributed to
the truth object that owns most of its vectors. The floors are below what the defaults reach
on the 24-sonar ring (see the report), and far above what a coin or a constant label gets.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from bench.cba_figures import ANALYSE, SampleResult, accuracy_table, figure, run_figure

METHODS = ("cba1", "cba2")
Runs = dict[tuple[str, str], list[SampleResult]]


@pytest.fixture(scope="module")
def runs() -> Runs:
    return {
        (name, method): run_figure(figure(name), ANALYSE[method])
        for name in ("fig23", "fig24", "fig25")
        for method in METHODS
    }


def _share(hits: list[bool]) -> float:
    assert hits, "nothing to judge"
    return sum(hits) / len(hits)


# ----------------------------------------------------------------------------- Fig. 23


@pytest.mark.parametrize("method", METHODS)
def test_fig23_walls_are_line_like_and_the_edge_moving_across_itself_is_not(
    runs: Runs, method: str
) -> None:
    res = runs[("fig23", method)]
    for wall in ("1", "3", "5"):  # Table II: 0.18, -, 0.10
        # Clusters within the noise scale (one sonar on one spot) have no shape to measure.
        ratios = [
            r.stats.std_ratio for sr in res for o, _, _, r in sr.clusters
            if o == wall and np.sqrt(r.stats.eigvals_px2[0]) >= 2.0
        ]
        assert len(ratios) >= 15 and _share([x < 0.3 for x in ratios]) >= 0.9, wall
    # Object 4 (Table II: 0.39): its main cluster, the merged tracks, is broad.
    main = []
    for sr in res:
        mine = [r for o, _, _, r in sr.clusters if o == "4"]
        if mine:
            main.append(max(mine, key=lambda r: r.stats.n).stats.std_ratio > 0.3)
    assert len(main) >= 15 and _share(main) >= 0.9


@pytest.mark.parametrize("method", METHODS)
def test_fig23_edge_sliding_along_itself_is_found_by_time_pemd(runs: Runs, method: str) -> None:
    res = runs[("fig23", method)]
    two = [(lab, r.rule) for sr in res for o, lab, _, r in sr.clusters if o == "2"]
    assert len(two) >= 10
    assert _share([lab == "dynamic" for lab, _ in two]) >= 0.9
    assert _share([rule == "pemd" for _, rule in two]) >= 0.8


@pytest.mark.parametrize("method", METHODS)
def test_fig23_every_object_labelled_correctly(runs: Runs, method: str) -> None:
    table = accuracy_table(runs[("fig23", method)])
    for obj in ("1", "2", "3", "4", "5"):
        correct, total = table[obj]
        # At most two wrong clusters per object: CBA-II's two are object 3's first sample
        # pair (samples 5-6, three echoes of one beam, one jump by the cone jitter).
        assert total >= 10 and total - correct <= 2 and correct / total >= 0.85, (
            obj, correct, total,
        )


def _splits(res: list[SampleResult], obj: str) -> tuple[int, int]:
    """(samples where clustering split ``obj`` into >= 2 real clusters, of which CCM left it
    as one merged cluster)."""
    split = merged = 0
    for sr in res:
        st = sr.stages
        raw = Counter(
            sr.owner_of(np.flatnonzero(st.labels == lab))
            for lab in np.unique(st.labels)
            if np.count_nonzero(st.labels == lab) >= 3
        )
        if raw[obj] >= 2:
            split += 1
            merged += Counter(sr.owner_of(g) for g in st.groups)[obj] == 1
    return split, merged


@pytest.mark.parametrize("method", METHODS)
def test_fig23_split_wall_and_two_part_dynamic_object_merge(runs: Runs, method: str) -> None:
    res = runs[("fig23", method)]
    # The split cluster of Fig. 23(b): the long walls abeam, where the walk leaves a wall
    # between two sonars' tracks and re-enters it (which wall splits depends on the walk).
    split, merged = map(sum, zip(_splits(res, "1"), _splits(res, "5"), strict=True))
    assert split >= 10 and merged / split >= 0.9, (split, merged)
    split, merged = _splits(res, "4")  # object 4 "decomposed into two linear clusters"
    assert split >= 10 and merged / split >= 0.6, (split, merged)


@pytest.mark.parametrize("method", METHODS)
def test_fig23_outlier_beside_object_5_is_dropped(runs: Runs, method: str) -> None:
    """Fig. 23(b), §3.1: the outlier beside object 5 is never reported as an object."""
    res = runs[("fig23", method)]
    # The post is really in the windows, but as stray points, never as a track of its own.
    post_rows = [sr.owner_points.get("post", 0) for sr in res]
    assert sum(n > 0 for n in post_rows) >= 8 and max(post_rows) <= 2, post_rows
    post_alone = natural = 0
    for sr in res:
        st = sr.stages
        assert all(owner != "post" for owner, _, _, _ in sr.clusters), sr.seq
        reported = np.concatenate([r.stats.indices for r in st.reports])
        for lab in np.unique(st.labels):
            idx = np.flatnonzero(st.labels == lab)
            if idx.size < 3:
                assert not np.isin(idx, reported).any(), (sr.seq, idx)
                owners = {sr.row_owner[i] for i in idx}
                post_alone += owners == {"post"}
                natural += "post" not in owners
        assert all(r.stats.n >= 3 for r in st.reports)
    if method == "cba1":
        # CBA-I's walk isolates the post as its own noise cluster (the circle of Fig. 23b).
        # GK has no such rule: on this scene it puts the post's vectors into neighbouring
        # clusters, where the owner check above sees that they stay a minority.
        assert post_alone >= 5, post_alone
        assert natural >= 5  # stray echoes (cone edges, grazing hits) do occur on the ring


# ----------------------------------------------------------------------------- Fig. 24


def _coupled_samples(res: list[SampleResult]) -> list[int]:
    """Samples where one merged cluster holds >= 5 vectors of each walker (Fig. 24b)."""
    out = []
    for sr in res:
        for g in sr.stages.groups:
            owners = Counter(sr.row_owner[i] for i in g)
            if owners["A"] >= 5 and owners["B"] >= 5:
                out.append(sr.seq)
                break
    return out


@pytest.mark.parametrize("method", METHODS)
def test_fig24_crisscrossing_walkers_come_out_as_two_dynamic_clusters(
    runs: Runs, method: str
) -> None:
    # The decisive samples: CBA-I clusters both walkers as one entity (Fig. 24b). CBA-II is
    # judged at the same samples, whether GK or the decoupling keeps them apart.
    decisive = _coupled_samples(runs[("fig24", "cba1")])
    assert len(decisive) >= 2
    by_seq = {sr.seq: sr for sr in runs[("fig24", method)]}
    good = []
    for seq in decisive:
        sr = by_seq[seq]
        ok = True
        for walker in ("A", "B"):  # each walker's own (largest) cluster, labelled dynamic
            mine = [(r.stats.n, lab) for o, lab, _, r in sr.clusters if o == walker]
            ok &= bool(mine) and max(mine)[1] == "dynamic"
        good.append(ok)
    # CBA-I at every decisive sample; CBA-II's GK grabs the fading walker's last few vectors
    # into the other's cluster once (the tendency §3.2.4 names), so: at most one miss.
    assert all(good) if method == "cba1" else sum(good) >= len(good) - 1, (decisive, good)


@pytest.mark.parametrize("method", METHODS)
def test_fig24_objects_labelled_correctly_in_a_clear_majority(runs: Runs, method: str) -> None:
    table = accuracy_table(runs[("fig24", method)])
    for obj, floor in (("A", 0.75), ("B", 0.75), ("wall-left", 0.9), ("wall-right", 0.8)):
        correct, total = table[obj]
        assert total >= 10 and correct / total >= floor, (obj, correct, total)


# ----------------------------------------------------------------------------- Fig. 25


def _main_labels_right(sr: SampleResult) -> dict[str, bool]:
    """Per object reported in this sample: whether its largest cluster (the object as the
    method reports it) carries the right label."""
    out = {}
    for obj in {o for o, *_ in sr.clusters}:
        _, lab, dyn = max((r.stats.n, lab, dyn) for o, lab, dyn, r in sr.clusters if o == obj)
        out[obj] = (lab == "dynamic") == dyn
    return out


@pytest.mark.parametrize("method", METHODS)
def test_fig25_all_five_classified_correctly(runs: Runs, method: str) -> None:
    res = runs[("fig25", method)]
    objects = ("1", "2", "3", "4", "5")
    # Per sample: each object's largest cluster carries the right label in all but at most
    # two of the 17 samples (what fails is the leaving objects 1 and 4 at the last samples,
    # seen by one sonar each, whose track mimics a static slanted wall: module doc of
    # services.classifiers.cba.classify, "Limitation"), and in most samples every object at
    # once, as in Fig. 25(c).
    right = [_main_labels_right(sr) for sr in res]
    for obj in objects:
        hits = [r[obj] for r in right if obj in r]
        assert len(hits) >= 15 and len(hits) - sum(hits) <= 2, (obj, hits)
    every = sum(all(r.get(obj, False) for obj in objects) for r in right)
    assert every >= 12, every  # measured: cba1 13, cba2 12 of 17
    # The static ones in every sample, all their clusters.
    table = accuracy_table(res)
    for obj in ("3", "5"):
        correct, total = table[obj]
        assert total >= 15 and total - correct <= 1, (obj, correct, total)
    # Every cluster, fragments included: at least 70% right for each object.
    for obj in objects:
        correct, total = table[obj]
        assert total >= 15 and correct / total >= 0.7, (obj, correct, total)
    # Fig. 25(c): samples where every object is one correctly labelled cluster.
    whole = sum(
        all(
            [(lab == "dynamic") == dyn for o, lab, dyn, _ in sr.clusters if o == obj] in ([True],)
            for obj in objects
        )
        for sr in res
    )
    assert whole >= 8, whole  # measured: cba1 10, cba2 11 of 17
