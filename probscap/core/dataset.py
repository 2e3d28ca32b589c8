"""Simulated data sets as ``probscap simulate`` writes them: the folder layout and its reader.

Layout of a data set folder ``OUT``::

    OUT/manifest.json          config, versions, seeds, per-sample status and quality check
    OUT/scene.toml             the config used (effective, defaults filled in)
    OUT/calibration.json       the common box, its 8 corners (calibration frame) and their
                               exact projections in every view; the [scene] phantom's beads
                               (world mm) and their exact pixels, when it has one
    OUT/samples/000000/
        mesh.ply               the sampled mesh (mm, LPS)
        landmarks.json         3D landmarks (Scalismo JSON)
        coefficients.npy       shape coefficients (float64, (rank,))
        views.json             the views ({"views": [...]})
        NAME.png               16-bit image of view NAME (0..65535 <- 0..png_max)
        NAME.npy               the float32 image (-ln I/I0, or the 0/1 silhouette)
        NAME_mask.png          8-bit 0/255 silhouette of the target object alone (exact)
        NAME_landmarks.json    2D landmarks, (u, v) pixels (Scalismo JSON with 2 coordinates)
        volume.nii.gz          the HU volume on the common grid (only with [simulate] write_volume)
        sample.json            written last: status, seeds, attempts, quality, PNG scale

A sample counts as finished only when its ``sample.json`` exists and every
file it lists is there (:func:`is_finished`); :func:`open_dataset` reads the
finished, non-failed samples in index order. Files load on demand.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from probscap.errors import InputError

__all__ = ["open_dataset", "Dataset", "Sample", "sample_dir", "is_finished", "SAMPLE_DIGITS", "COMPONENTS"]

#: Sample folders are named by their index with this many digits.
SAMPLE_DIGITS = 6
#: Parts of an image a data set may hold beside it ([simulate] components): NAME_<component>.npy.
COMPONENTS = ("bone",)


def sample_dir(out, index: int) -> Path:
    """Folder of sample ``index`` under data set ``out``."""
    return Path(out) / "samples" / f"{int(index):0{SAMPLE_DIGITS}d}"


def is_finished(folder: Path) -> bool:
    """Whether sample folder ``folder`` is complete: its ``sample.json`` exists and every file it lists is there."""
    record = folder / "sample.json"
    if not record.is_file():
        return False
    try:
        data = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return False
    return all((folder / f).is_file() for f in data.get("files", []))


@dataclass(frozen=True)
class Sample:
    """One sample of a data set; files load on demand."""

    folder: Path
    index: int
    record: dict

    @property
    def status(self) -> str:
        return self.record.get("status", "")

    @property
    def view_names(self) -> list[str]:
        files = self.record.get("files", [])
        npy = [f[: -len(".npy")] for f in files if f.endswith(".npy") and f != "coefficients.npy"]
        return [v for v in npy if not any(v.endswith(f"_{c}") and v[: -len(c) - 1] in npy for c in COMPONENTS)]

    def component(self, view: str, name: str = "bone") -> np.ndarray:
        """The float32 line integral (rows, cols) of one part of the image of ``view`` (``[simulate] components``),
        e.g. the bones'."""
        return np.load(self._file(f"{view}_{name}.npy"), allow_pickle=False)

    def has_component(self, view: str, name: str = "bone") -> bool:
        """Whether the sample holds that part of the image of ``view``."""
        return f"{view}_{name}.npy" in self.record.get("files", [])

    def image(self, view: str) -> np.ndarray:
        """The float32 image (rows, cols) of ``view`` (``-ln I/I0`` or a 0/1 silhouette)."""
        return np.load(self._file(f"{view}.npy"), allow_pickle=False)

    def png(self, view: str) -> np.ndarray:
        """The 16-bit PNG (rows, cols) uint16 of ``view``."""
        import cv2

        return cv2.imread(str(self._file(f"{view}.png")), cv2.IMREAD_UNCHANGED)

    def mask(self, view: str) -> np.ndarray:
        """The target object's silhouette (rows, cols) bool in ``view``."""
        import cv2

        return cv2.imread(str(self._file(f"{view}_mask.png")), cv2.IMREAD_UNCHANGED) > 127

    def landmarks_2d(self, view: str) -> dict:
        """Landmark id -> (u, v) (2,) pixels in ``view``."""
        from probscap.core.landmarks.io import read_landmarks

        return {lm.id: lm.point for lm in read_landmarks(self._file(f"{view}_landmarks.json"), dim=2)}

    def landmarks_3d(self) -> dict:
        """Landmark id -> (3,) mm."""
        from probscap.core.landmarks.io import read_landmarks

        return {lm.id: lm.point for lm in read_landmarks(self._file("landmarks.json"), dim=3)}

    def views(self) -> dict:
        """View name -> View."""
        from probscap.core.geometry.view import load_views

        return {v.name: v for v in load_views(self._file("views.json"))}

    def mesh(self):
        from probscap.core.mesh.mesh import read_mesh

        return read_mesh(self._file("mesh.ply"))

    def coefficients(self) -> np.ndarray:
        return np.load(self._file("coefficients.npy"), allow_pickle=False)

    def _file(self, name: str) -> Path:
        p = self.folder / name
        if not p.is_file():
            raise InputError(
                f"{p}: missing in sample {self.index} (status {self.status!r}); it holds {self.record.get('files', [])}"
            )
        return p


class Dataset:
    """A data set folder written by :func:`simulate`."""

    def __init__(self, path):
        self.path = Path(path)
        mp = self.path / "manifest.json"
        if not mp.is_file():
            raise InputError(
                f"{self.path}: no manifest.json; not a probscap data set (make one with probscap simulate)"
            )
        self.manifest = json.loads(mp.read_text(encoding="utf-8"))
        found = []
        samples = self.path / "samples"
        if samples.is_dir():
            for d in sorted(samples.iterdir()):
                if d.is_dir() and d.name.isdigit() and is_finished(d):
                    found.append(Sample(d, int(d.name), json.loads((d / "sample.json").read_text(encoding="utf-8"))))
        self.samples = [s for s in found if s.status != "failed"]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, k: int) -> Sample:
        return self.samples[k]

    def __iter__(self):
        return iter(self.samples)

    @property
    def view_names(self) -> list[str]:
        return [v["name"] for v in self.manifest["config"]["scene"]["views"]]

    def calibration(self) -> dict:
        return json.loads((self.path / "calibration.json").read_text(encoding="utf-8"))


def open_dataset(path) -> Dataset:
    """Open a data set made by ``probscap simulate`` (finished, non-failed samples, in index order)."""
    return Dataset(path)
