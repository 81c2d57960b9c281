"""The recorded inputs of ``dynobs fit fusion``: every row the fit reads, scene by scene.

Fitting fusion's evidence table and track model reads two matrices
(:mod:`services.fusion.fit`): a row per fused candidate of the random dev scenes
(:func:`~services.fusion.fit.candidate_rows`, truth 1 = dynamic) for the table, and a row of
:data:`~services.fusion.core.TRACK_FEATURES` per track update of those scenes and the family
scenes (:func:`~services.fusion.fit.track_rows`, with fusion voting by the fitted table) for
the model. Making them means running every classifier over every scene, minutes of CPU for
the shipped 350 scenes; fitting on them takes seconds. So ``dynobs fit fusion`` writes them
(:data:`ROWS_FILE`), and ``dynobs fit fusion --from-rows`` refits from them:
``tests/eval/test_fit.py`` refits the shipped files from the shipped rows byte for byte, and
checks the rows of a few scenes against a fresh run of every classifier over them (as
``dynobs fit fusion-parked`` does with its reports; decision:
docs/decisions/fusion-fit-rows.md).

Every row is rounded to :data:`ROW_DECIMALS` places and kept as float32 *before* anything is
fitted on it, in the fresh fit as in the refit: both fit on the very numbers the file holds.

The file is an xz stream: one line of JSON (what the rows are: the command that wrote them,
the methods and features, the scenes in order), then six arrays in numpy's ``.npy`` format
(the rows, their truth and the rows per scene, for the table and for the model). Columns are
stored contiguous (a feature's values side by side), which compresses better; the shipped
file is 2.46 MB.
"""

from __future__ import annotations

import json
import lzma
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ROWS_FILE = REPO / "docs" / "eval" / "fit" / "fusion_rows.xz"
"""The shipped rows, written by the shipped ``dynobs fit fusion`` (deploy/fit.py)."""
ROW_DECIMALS = 3
"""Places every row is rounded to (a thousandth of a px, px/sample or rad: far below any
split the trees could make use of between two dev scenes' rows)."""
FORMAT = "dynobs fit rows 1"
"""The first JSON key's value: what kind of file this is, and its version."""
_ARRAYS = ("candidates", "candidate_truth", "candidate_counts", "tracks", "track_truth",
           "track_counts")


def quantised(rows: np.ndarray) -> np.ndarray:
    """`rows` rounded to :data:`ROW_DECIMALS` places and stored as float32: what the file
    keeps, and what every fit reads (as float64)."""
    return np.round(np.asarray(rows, dtype=float), ROW_DECIMALS).astype(np.float32)


@dataclass(frozen=True)
class FitRows:
    """The rows of one ``dynobs fit fusion`` and what they came from."""

    command: str
    """The command that made them (``dynobs fit fusion --suite dev ...``)."""
    methods: tuple[str, ...]
    """The methods of the candidate rows' columns (two per method, :func:`vote_row`)."""
    features: tuple[str, ...]
    """The track rows' columns (:data:`TRACK_FEATURES` when they were made)."""
    candidate_scenes: tuple[str, ...]
    """The scenes of the candidate rows, in order (the random dev scenes)."""
    track_scenes: tuple[str, ...]
    """The scenes of the track rows, in order (the random ones, then each family's)."""
    candidates: np.ndarray
    """(N, 2M) float32, :func:`quantised`."""
    candidate_truth: np.ndarray
    """(N,) uint8, 1 = dynamic."""
    candidate_counts: np.ndarray
    """(len(candidate_scenes),) int64: rows per scene."""
    tracks: np.ndarray
    """(K, F) float32, :func:`quantised`."""
    track_truth: np.ndarray
    """(K,) uint8."""
    track_counts: np.ndarray
    """(len(track_scenes),) int64."""

    def __post_init__(self) -> None:
        checks = [
            (self.candidates.ndim == 2 and self.candidates.shape[1] == 2 * len(self.methods),
             f"candidates: want (N, {2 * len(self.methods)}), got {self.candidates.shape}"),
            (self.tracks.ndim == 2 and self.tracks.shape[1] == len(self.features),
             f"tracks: want (K, {len(self.features)}), got {self.tracks.shape}"),
            (self.candidate_truth.shape == (len(self.candidates),),
             "candidate_truth: not one per candidate row"),
            (self.track_truth.shape == (len(self.tracks),), "track_truth: not one per track row"),
            (self.candidate_counts.shape == (len(self.candidate_scenes),)
             and int(self.candidate_counts.sum()) == len(self.candidates),
             "candidate_counts: do not add up to the candidate rows, one per scene"),
            (self.track_counts.shape == (len(self.track_scenes),)
             and int(self.track_counts.sum()) == len(self.tracks),
             "track_counts: do not add up to the track rows, one per scene"),
        ]
        for ok, what in checks:
            if not ok:
                raise ValueError(f"fit rows: {what}")

    @staticmethod
    def _slice(counts: np.ndarray, scenes: Sequence[str], name: str) -> slice:
        if name not in scenes:
            raise KeyError(f"fit rows: no scene {name!r}")
        i = list(scenes).index(name)
        start = int(counts[:i].sum())
        return slice(start, start + int(counts[i]))

    def scene_candidates(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The candidate rows and truth of scene `name`."""
        s = self._slice(self.candidate_counts, self.candidate_scenes, name)
        return self.candidates[s], self.candidate_truth[s]

    def scene_tracks(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The track rows and truth of scene `name`."""
        s = self._slice(self.track_counts, self.track_scenes, name)
        return self.tracks[s], self.track_truth[s]

    def write(self, path: Path) -> None:
        """Write the file (the same rows give the same bytes)."""
        meta = {"format": FORMAT, "command": self.command, "methods": list(self.methods),
                "features": list(self.features),
                "candidate_scenes": list(self.candidate_scenes),
                "track_scenes": list(self.track_scenes), "arrays": list(_ARRAYS)}
        path.parent.mkdir(parents=True, exist_ok=True)
        with lzma.open(path, "wb", preset=9) as f:
            f.write(json.dumps(meta).encode("utf-8") + b"\n")
            for name in _ARRAYS:
                arr = getattr(self, name)
                # Column-major: a feature's values side by side compress better.
                np.lib.format.write_array(f, np.asfortranarray(arr), allow_pickle=False)

    @classmethod
    def read(cls, path: Path) -> FitRows:
        """Read a file :meth:`write` wrote; ValueError naming the file for anything else."""
        try:
            with lzma.open(path, "rb") as f:
                meta = json.loads(f.readline())
                if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                    raise ValueError(f"not a {FORMAT!r} file")
                if meta.get("arrays") != list(_ARRAYS):
                    raise ValueError(f"arrays: want {list(_ARRAYS)}, got {meta.get('arrays')}")
                arrays = {name: np.lib.format.read_array(f, allow_pickle=False)
                          for name in _ARRAYS}
            return cls(command=str(meta["command"]), methods=tuple(meta["methods"]),
                       features=tuple(meta["features"]),
                       candidate_scenes=tuple(meta["candidate_scenes"]),
                       track_scenes=tuple(meta["track_scenes"]), **arrays)
        except (OSError, EOFError, lzma.LZMAError, json.JSONDecodeError, UnicodeDecodeError,
                KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: not a fusion fit rows file ({exc})") from exc


def scene_rows(scenes: Sequence[Sequence[Any]],
               make: Callable[[Sequence[Any]], tuple[np.ndarray, np.ndarray]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, truth, counts) of `make(scene)` (a (rows, truth) pair per scene) over `scenes`
    (at least one: the command refuses an empty suite), rows :func:`quantised`, truth uint8."""
    parts = [make(scene) for scene in scenes]
    rows = np.concatenate([quantised(X) for X, _ in parts])
    truth = np.concatenate([y for _, y in parts]).astype(np.uint8)
    counts = np.array([len(y) for _, y in parts], dtype=np.int64)
    return rows, truth, counts


def make_rows(command: str, scenarios: Sequence[Any], scenes: Sequence[Sequence[Any]],
              family_scenarios: Sequence[Any], family_scenes: Sequence[Sequence[Any]],
              methods: Sequence[str]) -> FitRows:
    """The rows of ``dynobs fit fusion`` from the collected samples of its scenes
    (:func:`deploy.fit_data.collect`): the candidate rows of the random `scenes`, the table
    fitted on them, then the track rows of `scenes` and `family_scenes` with that table."""
    from services.fusion.core import TRACK_FEATURES
    from services.fusion.fit import (
        candidate_rows,
        fit_config,
        fit_table,
        track_fit_config,
        track_rows,
    )

    cfg = fit_config()
    cand, cand_y, cand_n = scene_rows(scenes, lambda sc: candidate_rows(sc, methods, cfg))
    table = fit_table(cand.astype(float), cand_y.astype(float), methods, cfg)
    track_cfg = track_fit_config(table.evidence, table.bias)
    tracks, track_y, track_n = scene_rows([*scenes, *family_scenes],
                                          lambda sc: track_rows([sc], track_cfg))
    return FitRows(command=command, methods=tuple(methods), features=TRACK_FEATURES,
                   candidate_scenes=tuple(sc.name for sc in scenarios),
                   track_scenes=tuple(sc.name for sc in [*scenarios, *family_scenarios]),
                   candidates=cand, candidate_truth=cand_y, candidate_counts=cand_n,
                   tracks=tracks, track_truth=track_y, track_counts=track_n)


def fit_from_rows(rows: FitRows, forest: Mapping[str, Any] | None = None) -> tuple[Any, Any]:
    """(EvidenceFit, TrackFit): the table and the track model (with `forest`'s settings,
    default :data:`~services.fusion.fit.FOREST`) fitted on `rows`. ValueError when the rows
    were made for other methods or features than this code's."""
    from deploy.fit_data import FIT_METHODS
    from services.fusion.core import TRACK_FEATURES
    from services.fusion.fit import fit_config, fit_forest, fit_table

    if rows.methods != FIT_METHODS or rows.features != TRACK_FEATURES:
        raise ValueError("the rows were made for other methods or track features than this "
                         "code's: rerun `dynobs fit fusion` to make them again")
    table = fit_table(rows.candidates.astype(float), rows.candidate_truth.astype(float),
                      list(rows.methods), fit_config())
    track = fit_forest(rows.tracks.astype(float), rows.track_truth.astype(float), forest)
    return table, track
