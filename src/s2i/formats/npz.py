"""A plain folder of NumPy archives: one ``<episode>.npz`` per episode.

Layout::

    DATASET/
      <episode>.npz      one episode; its name is the file stem (natural order: ep2 before ep10)
      masks.json         optional: {"filter key": ["episode", ...]} (like robomimic's mask/)
      format.json        optional: {"format": "s2i-npz", "version": 1}; other versions are refused
      anything else      copied unchanged by the writer

Keys inside each archive:

    actions        (T, Da) float  required (``action`` is accepted too)
    <obs key>      (T, ...)       any per-step array, named freely: ``robot0_eef_pos`` (T, 3),
                                  ``robot0_eef_quat`` (T, 4) x, y, z, w, ``robot0_gripper_qpos``
                                  (T, G), camera frames ``agentview_image`` (T, H, W, 3) uint8;
                                  the KeyMap names them (key specs of :mod:`s2i.formats.keys`)
    anything else  arrays of other shapes (e.g. scalars) are passed through untouched

The writer adds to each annotated episode ``actions_original`` (the input's actions, with
``actions`` relabeled), ``s2i_boundaries`` (S+1,) int64 and the per-step ``s2i_segment_index``,
``s2i_quality``, ``s2i_score``, ``s2i_kept``, ``s2i_weight``; merges ``s2i_high``/``s2i_low`` into
``masks.json``; writes ``format.json`` and the run's configuration as ``s2i.json``. Archives of
episodes without an annotation are copied byte for byte.
"""

from __future__ import annotations

import functools
import json
import re
import shutil
import zipfile
import zlib
from pathlib import Path

import numpy as np

from s2i.episode import Annotation, Episode, KeyMap, float_actions
from s2i.errors import DataError, FormatError
from s2i.formats import base, columns
from s2i.formats.keys import DictSource, load_pose

FORMAT_NAME, FORMAT_VERSION = "s2i-npz", 1
ACTION_KEYS = ("actions", "action")


def _natural_key(name: str) -> list[object]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]


def _open_npz(path: Path):
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise DataError(
            f"{path} is not a readable .npz archive ({exc}); it may be truncated: write or copy it again"
        ) from None


def _member(z, key: str, path: Path) -> np.ndarray:
    """Array ``key`` of the open archive ``z`` (of file ``path``), refused where it cannot be read."""
    try:
        return z[key]
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise DataError(
                f"{path}: array {key!r} holds Python objects (dtype object), which s2i does not load: unpickling "
                "can run code; store it as a numeric or string array (e.g. np.asarray(values, dtype=float))"
            ) from None
        raise DataError(
            f"{path}: array {key!r} cannot be read ({exc}); the archive is damaged: write it again"
        ) from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise DataError(
            f"{path}: array {key!r} cannot be read ({exc}); the archive is damaged or truncated: write it again"
        ) from None


class NpzReader(base.DatasetReader):
    def __init__(self, path: Path, keys: KeyMap = KeyMap()) -> None:
        self.path = Path(path)
        self.keys = keys
        if not self.path.is_dir():
            raise FormatError(f"{self.path} is not a folder; the npz format is a folder of <episode>.npz files")
        fmt = self.path / "format.json"
        if fmt.is_file():
            try:
                info = json.loads(fmt.read_text())
            except ValueError as exc:
                raise FormatError(f"{fmt} is not valid JSON ({exc})") from exc
            if info.get("format") != FORMAT_NAME or info.get("version") != FORMAT_VERSION:
                raise FormatError(
                    f"{fmt}: unsupported npz dataset ({info.get('format')!r} version {info.get('version')!r}); "
                    f"this s2i reads {FORMAT_NAME!r} version {FORMAT_VERSION}"
                )
        entries = sorted(self.path.glob("*.npz"))
        odd = [p for p in entries if not p.is_file()]
        if odd:
            what = "a folder" if odd[0].is_dir() else "not a file (a broken link?)"
            raise DataError(
                f"{odd[0]} is {what}, not an .npz archive, so episode {odd[0].stem!r} cannot be read (nor copied); "
                f"if it holds the episode's .npy files, zip them into one {odd[0].name} file, else rename it "
                "without the .npz suffix (it is then copied unchanged)"
            )
        self._files = {p.stem: p for p in entries}
        if not self._files:
            raise DataError(f"{self.path} holds no .npz files")
        self._names = sorted(self._files, key=_natural_key)

    @property
    def names(self) -> list[str]:
        return list(self._names)

    @property
    def masks(self) -> dict[str, list[str]]:
        f = self.path / "masks.json"
        if not f.is_file():
            return {}
        try:
            masks = json.loads(f.read_text())
        except ValueError as exc:
            raise DataError(f"{f} is not valid JSON ({exc})") from exc
        if not isinstance(masks, dict) or not all(isinstance(v, list) for v in masks.values()):
            raise DataError(f"{f} must map filter keys to lists of episode names")
        return {str(k): [str(n) for n in v] for k, v in masks.items()}

    def file(self, name: str) -> Path:
        if name not in self._files:
            raise DataError(f"{self.path}: no episode named {name!r} (no {name}.npz)")
        return self._files[name]

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        """Every array of episode ``name``'s archive, as stored."""
        path = self.file(name)
        with _open_npz(path) as z:
            return {k: _member(z, k, path) for k in z.files}

    def load(self, name: str) -> Episode:
        path = self.file(name)
        where = f"{path}"
        with _open_npz(path) as z:
            files = set(z.files)
            key = (
                base.ORIGINAL_ACTIONS
                if base.ORIGINAL_ACTIONS in files
                else next((k for k in ACTION_KEYS if k in files), None)
            )
            if key is None:
                raise DataError(f"{where} has no 'actions' array; keys are {', '.join(sorted(files))}")
            actions = float_actions(_member(z, key, path), where)
            # Arrays load lazily (NpzFile reads a member on access): only KeyMap keys are read.
            source = DictSource({k: functools.partial(_member, z, k, path) for k in files})
            pos, quat, grip, images = load_pose(source, self.keys, where)
        return Episode(name=name, actions=actions, eef_pos=pos, eef_quat=quat, gripper=grip, images=images)

    def annotation(self, name: str) -> Annotation | None:
        path = self.file(name)
        with _open_npz(path) as z:
            if base.BOUNDARIES not in z.files:
                return None
            return base.stored_annotation(
                str(path),
                z.files,
                lambda k: _member(z, k, path),
                actions=(lambda: _member(z, "actions", path)) if base.ORIGINAL_ACTIONS in z.files else None,
                kept=(lambda: _member(z, base.KEPT, path).astype(bool)) if base.KEPT in z.files else None,
            )


def _compressed(path: Path) -> bool:
    """True if the archive was written by ``np.savez_compressed`` (so the copy is compressed too)."""
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        return bool(infos) and infos[0].compress_type == zipfile.ZIP_DEFLATED


def _savez(path: Path, arrays: dict[str, np.ndarray], compressed: bool) -> None:
    """``np.savez``/``np.savez_compressed`` of ``arrays`` to ``path``, closing the archive also
    when a write fails (a full disk), so that the error is raised once and no half-closed archive
    reports it again when garbage-collected ("Exception ignored in ZipFile.__del__")."""
    zf = zipfile.ZipFile(
        path, mode="w", compression=zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED, allowZip64=True
    )
    try:
        for key, value in arrays.items():
            with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    except BaseException:
        try:
            zf.close()
        except OSError:
            pass  # the same failing write; the first error is the one raised
        raise
    zf.close()


def annotate_arrays(arrays: dict[str, np.ndarray], ann: Annotation, where: str) -> dict[str, np.ndarray]:
    """One episode's arrays plus ``ann`` (relabeled ``actions``, originals kept, s2i's keys)."""
    out = dict(arrays)
    key = next((k for k in ACTION_KEYS if k in out), None)
    if key is None:
        raise DataError(f"{where} has no 'actions' array")
    original = out.get(base.ORIGINAL_ACTIONS, out[key])
    orig2d = original[:, None] if original.ndim == 1 else original
    columns.check_annotation(ann, orig2d.shape[0], orig2d.shape[1], where)
    if ann.actions is not None:
        out[base.ORIGINAL_ACTIONS] = original
        out[key] = columns.output_actions(orig2d, ann).reshape(original.shape)
    else:  # input relabeled by an earlier run, nothing relabeled now: restore its originals
        out[key] = original
        out.pop(base.ORIGINAL_ACTIONS, None)
    out.update(columns.step_columns(ann, orig2d.shape[0]))
    out[base.BOUNDARIES] = ann.boundaries.astype(np.int64)
    return out


class NpzFormat(base.DatasetFormat[NpzReader]):
    name = "npz"
    description = "folder of <episode>.npz archives (actions + per-step observation arrays)"
    reader_type = NpzReader
    source_kind = "an npz folder"

    def detect(self, path: Path) -> bool:
        path = Path(path)
        # A LeRobot or zarr folder never holds top-level .npz files, so this cannot misfire on them.
        return path.is_dir() and any(p.suffix == ".npz" for p in path.iterdir())

    def open(self, path: Path, keys: KeyMap = KeyMap()) -> NpzReader:
        return NpzReader(path, keys)

    def written_by_s2i(self, path: Path) -> bool:
        path = Path(path)
        return (
            not path.is_symlink()
            and path.is_dir()
            and (path / "s2i.json").is_file()
            and (path / "format.json").is_file()
        )

    def write_into(self, source: NpzReader, tmp: Path, annotations: base.AnnotationStream, metadata: dict) -> None:
        masks = source.masks
        for item in source.path.iterdir():  # other files first: README, calibration, ...
            if item.suffix == ".npz" or item.name in ("masks.json", "format.json", "s2i.json"):
                continue
            (shutil.copytree if item.is_dir() else shutil.copyfile)(item, tmp / item.name)
        for name, ann in annotations.in_source_order():  # one episode in memory at a time
            src = source.file(name)
            if ann is None:
                shutil.copyfile(src, tmp / src.name)
                continue
            arrays = annotate_arrays(source.arrays(name), ann, str(src))
            _savez(tmp / src.name, arrays, compressed=_compressed(src))
        masks.update(annotations.masks())
        (tmp / "masks.json").write_text(json.dumps(masks, indent=1))
        (tmp / "format.json").write_text(json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION}))
        # Always present: it marks the folder as s2i's own, which --overwrite may replace.
        (tmp / "s2i.json").write_text(json.dumps(metadata, indent=1))


base.register(NpzFormat())

__all__ = ["NpzFormat", "NpzReader", "annotate_arrays", "FORMAT_NAME", "FORMAT_VERSION"]
