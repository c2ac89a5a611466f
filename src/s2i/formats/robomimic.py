"""robomimic HDF5: ``data/demo_i/{actions, states, rewards, dones, obs/*, next_obs/*}``, ``mask/*``.

Reading is lazy and read-only (h5py mode ``"r"``). Writing copies the source file byte for byte
to a temporary sibling, adds s2i's datasets to each annotated demo (names in
:mod:`s2i.formats.base`), replaces ``actions`` by the relabeled ones (the input's stay in
``actions_original``), adds the ``mask/s2i_high`` / ``mask/s2i_low`` filter keys, and renames the
copy into place. Everything else (attributes, ``env_args``, ``model_file``, other masks, every obs
key, states) is preserved because it is never touched.

What the writer writes into (``data``, ``mask``, each annotated demo group, its ``actions``) must
be part of the copy: where one of them is a soft or external link (or ``actions`` a virtual
dataset), the copy's link would lead the write into another file, an input. Such an object is
first replaced in the copy by a copy of what the link points to, resolved through the source
opened read-only (as the reader resolved it), see :func:`_own`.

:func:`write_pieces` writes a different kind of dataset: a new file whose demos are pieces of the
source's demos (chosen steps, with actions of their own), as a policy benchmark trains on.
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from s2i.episode import HIGH, Annotation, Episode, KeyMap, float_actions
from s2i.errors import DataError, FormatError
from s2i.formats import base, columns
from s2i.formats.keys import DictSource, load_pose
from s2i.io import atomic_path

#: Bytes of HDF5 metadata cache per open file. HDF5's adaptive default grows to 32 MiB per file
#: as groups are visited; s2i visits each demo once, so a large cache only holds demos already
#: done, and memory would grow with the dataset up to that size (twice: input and output).
METADATA_CACHE = 2 << 20


#: Demo groups a reader visits before it reopens its file. HDF5 keeps memory for every object
#: header visited for as long as a file stays open, even with the metadata cache bounded, and
#: malloc_trim does not return it; reopening bounds it (docs/log/scale.md, "2026-12-17, robomimic reader and
#: writer: memory flat at 16k demos").
REOPEN_EVERY = 1024


def small_metadata_cache(f: h5py.File) -> h5py.File:
    """Bound ``f``'s HDF5 metadata cache to :data:`METADATA_CACHE` bytes (contents unaffected)."""
    config = f.id.get_mdc_config()
    config.set_initial_size = True
    config.initial_size = config.min_size = METADATA_CACHE // 2
    config.max_size = METADATA_CACHE
    f.id.set_mdc_config(config)
    return f


def _natural_key(name: str) -> list[object]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]


def vds_source_candidates(path: Path, name: str) -> list[Path]:
    """Where HDF5 looks for source file ``name`` of a virtual dataset in the file ``path``, in
    its order ("." is the file itself): an absolute name first, then the name (an absolute one's
    last part) under each folder of ``HDF5_VDS_PREFIX`` (``${ORIGIN}`` = the file's folder),
    beside the file, in the working folder, and beside the file with its links resolved."""
    if name == ".":
        return [Path(path)]
    folder = Path(os.path.abspath(path)).parent
    given = Path(name)
    rel = Path(given.name) if given.is_absolute() else given
    out = [given] if given.is_absolute() else []
    for prefix in filter(None, os.environ.get("HDF5_VDS_PREFIX", "").split(":")):
        out.append(Path(prefix.replace("${ORIGIN}", str(folder))) / rel)
    return [*out, folder / rel, Path.cwd() / rel, Path(os.path.realpath(path)).parent / given]


def open_h5(path: Path, mode: str = "r") -> h5py.File:
    """``h5py.File(path, mode)``, with HDF5's terse refusals of an input said in words: a file
    cut short, a file another process holds open for writing (HDF5's file lock)."""
    try:
        return h5py.File(path, mode)
    except OSError as exc:
        text = str(exc)
        m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", text)
        if m:
            raise DataError(
                f"{path} is truncated: it has {m.group(1)} bytes but its HDF5 header says {m.group(2)}; it was copied "
                "or downloaded incompletely (or its writer was killed): copy it again from its source"
            ) from None
        if "unable to lock file" in text:
            raise DataError(
                f"{path} is in use: another process holds it open for writing (HDF5's file lock, errno 11, resource "
                "temporarily unavailable); wait until that process closes it (close the program or notebook writing "
                "it). Only if nothing writes to the file any more (a stale lock, e.g. on a network filesystem), run "
                "with HDF5_USE_FILE_LOCKING=FALSE"
            ) from None
        if isinstance(exc, (FileNotFoundError, PermissionError, IsADirectoryError)):
            raise
        raise DataError(
            f"{path} cannot be opened as an HDF5 file ({' '.join(text.split())}); it is damaged or incomplete (cut "
            "short by a copy, a download or a killed writer?): copy it again from its source"
        ) from None


class RobomimicReader(base.DatasetReader):
    def __init__(self, path: Path, keys: KeyMap = KeyMap()) -> None:
        self.path = Path(path)
        self.keys = keys
        if not h5py.is_hdf5(self.path):
            raise FormatError(f"{self.path} is not an HDF5 file; give a robomimic .hdf5 dataset")
        self._visits = 0
        self._sources_ok: set[tuple[str, str]] = set()  # virtual datasets' sources found present
        self._open()
        if "data" not in self._file:
            self._file.close()
            raise DataError(f"{self.path} has no 'data' group; it is not a robomimic dataset")
        links = list(self._data.keys())  # listed first: a visit may reopen the file under an iteration
        self._names = sorted((k for k in links if isinstance(self._entry(k), h5py.Group)), key=_natural_key)
        if not self._names:
            self._file.close()
            raise DataError(f"{self.path}: 'data' holds no demos")
        # Keyed by the object's file name and address, not its h5py id (which would keep every
        # group open at once) nor HDF5's file number (which changes when the file is reopened).
        seen: dict[tuple, str] = {}
        for name in self._names:
            group = self._visit(name)
            first = seen.setdefault((group.file.filename, tuple(h5py.h5g.get_objinfo(group.id).objno)), name)
            if first != name:
                self._file.close()
                raise DataError(
                    f"{self.path}: {first} and {name} are the same demo (two HDF5 links to one group), so it "
                    f"would be processed twice; remove one link, or pass --demos without {name}"
                )

    @property
    def names(self) -> list[str]:
        return list(self._names)

    @property
    def masks(self) -> dict[str, list[str]]:
        if "mask" not in self._file:
            return {}
        # Filter keys are datasets of names; anything else under mask/ (a group) is not one.
        masks = {k: self._file["mask"].get(k) for k in self._file["mask"]}
        return {
            k: [n.decode() if isinstance(n, bytes) else str(n) for n in np.atleast_1d(v[()])]
            for k, v in masks.items()
            if isinstance(v, h5py.Dataset)
        }

    @property
    def env_args(self) -> dict:
        raw = self._data.attrs.get("env_args")
        return json.loads(raw) if raw is not None else {}

    def obs_keys(self, name: str | None = None) -> list[str]:
        demo = self._data[name or self._names[0]]
        return sorted(demo["obs"].keys()) if "obs" in demo else []

    def describe(self) -> dict[str, object]:
        return {"obs_keys": self.obs_keys()}

    @property
    def attrs(self) -> dict:
        """The attributes of ``data`` (``env_args``, ``total``, and what writers added: ``s2i``,
        :func:`write_pieces`' ``attrs``), as stored."""
        return dict(self._data.attrs)

    @property
    def s2i_metadata(self) -> dict:
        """The run record an s2i writer stored (``data.attrs["s2i"]``, e.g. ``config``,
        ``action_type``); {} for a file s2i did not write."""
        return json.loads(self._data.attrs.get("s2i", "{}"))

    def length(self, name: str) -> int:
        """Steps of demo ``name`` (its ``actions``' length), without reading them."""
        demo = self._demo(name)
        if "actions" not in demo:
            raise DataError(f"{self.path}: {name} has no 'actions' dataset")
        return int(demo["actions"].shape[0])

    def has(self, name: str, key: str) -> bool:
        """Demo ``name`` holds a dataset ``key`` (e.g. ``"s2i_weight"``, ``"obs/object"``)."""
        return isinstance(self._demo(name).get(key), h5py.Dataset)

    def values(self, name: str, key: str) -> np.ndarray:
        """Every value of dataset ``key`` of demo ``name`` as stored (e.g. ``"actions"``,
        ``"obs/object"``, ``"states"``): no relabeling undone, no pose keys applied; refused where
        HDF5 would read fill values instead of data (as :meth:`load` refuses them)."""
        demo = self._demo(name)
        ds = demo.get(key)
        if not isinstance(ds, h5py.Dataset):
            raise DataError(f"{self.path}: {name} has no dataset {key!r}")
        return self._values(ds, f"{self.path}: {name}", key)

    def _open(self) -> None:
        self._file = small_metadata_cache(open_h5(self.path))
        self._data = self._file.get("data")

    def _visit(self, name: str) -> h5py.Group:
        """``data/name``, reopening the file every :data:`REOPEN_EVERY` visits (everything read
        from the file is read eagerly, so no caller holds an object of the old handle)."""
        self._visits += 1
        if self._visits % REOPEN_EVERY == 0:
            self._file.close()
            self._open()
        return self._data[name]

    def _entry(self, name: str) -> object:
        """``data/name``; a link there that leads nowhere is refused, naming where it points."""
        try:
            return self._visit(name)
        except (KeyError, OSError):  # h5py's errors for a dangling soft or external link
            link = self._data.get(name, getlink=True)
            if isinstance(link, h5py.SoftLink):
                target = f"a soft link to {link.path}, which does not exist in the file"
            elif isinstance(link, h5py.ExternalLink):
                target = f"an external link to {link.path} in {link.filename}, which cannot be opened"
            else:
                target = "an object that cannot be opened"
            self._file.close()
            raise DataError(
                f"{self.path}: data/{name} is {target}; repair the link or remove it from a copy of the file "
                f"(h5py: del f['data/{name}'])"
            ) from None

    def _demo(self, name: str) -> h5py.Group:
        if name not in self._data:
            raise DataError(f"{self.path}: no demo named {name!r}")
        return self._visit(name)

    def load(self, name: str) -> Episode:
        demo = self._demo(name)
        where = f"{self.path}: {name}"
        if "actions" not in demo:
            raise DataError(f"{where} has no 'actions' dataset")
        # s2i always processes the input's original actions, also when the input is an s2i output.
        try:
            return self._load(demo, name, where)
        except (KeyError, OSError) as exc:  # h5py's way of saying a link or object cannot be opened
            raise DataError(
                f"{where}: cannot read it ({exc}); a dataset is missing or a link points to a missing "
                "file (an HDF5 external link?): repair the file or leave the demo out with --demos"
            ) from None

    def _load(self, demo: h5py.Group, name: str, where: str) -> Episode:
        key = base.ORIGINAL_ACTIONS if base.ORIGINAL_ACTIONS in demo else "actions"
        actions = float_actions(self._values(demo[key], where, key), where)
        obs = demo["obs"] if "obs" in demo else None
        if obs is None:
            raise DataError(f"{where} has no 'obs' group")
        t = actions.shape[0]
        for key, ds in obs.items():
            if not isinstance(ds, h5py.Dataset):  # None: a link whose target cannot be opened
                raise DataError(
                    f"{where}: obs/{key} is {'a broken link' if ds is None else 'not a dataset'}; repair the file "
                    "(an HDF5 external link to a missing file?) or leave the demo out with --demos"
                )
            if not ds.shape:
                raise DataError(f"{where}: obs/{key} is a scalar; every obs key must hold one row per step")
            if ds.shape[0] != t:
                raise DataError(
                    f"{where}: obs/{key} has {ds.shape[0]} steps but actions have {t}; "
                    "every per-step array must have the same length"
                )

        # Key specs (slices, dimension names, fk(...)) work as in every other format; obs arrays
        # are read only when a spec asks for them.
        source = DictSource({key: functools.partial(self._values, ds, where, f"obs/{key}") for key, ds in obs.items()})
        eef_pos, eef_quat, gripper, images = load_pose(source, self.keys, where)
        return Episode(
            name=name,
            actions=actions,
            eef_pos=eef_pos,
            eef_quat=eef_quat,
            gripper=gripper,
            images=images,
            attrs=dict(demo.attrs),
        )

    def annotation(self, name: str) -> Annotation | None:
        demo = self._demo(name)
        if base.BOUNDARIES not in demo:
            return None
        where = f"{self.path}: {name}"

        def values(key: str) -> np.ndarray:
            return self._values(demo[key], where, key)

        return base.stored_annotation(
            where,
            [k for k in (base.QUALITY, base.SCORE) if k in demo],
            values,
            actions=(lambda: values("actions")) if base.ORIGINAL_ACTIONS in demo else None,
            kept=(lambda: values(base.KEPT).astype(bool)) if base.KEPT in demo else None,
        )

    def _values(self, ds: h5py.Dataset, where: str, key: str) -> np.ndarray:
        """Every value of ``ds`` (``key`` of the demo at ``where``), refused where HDF5 would
        return its fill value instead of data: chunks never written, a virtual dataset's source
        that is missing (HDF5 reads neither as an error)."""
        if ds.is_virtual:
            for src in ds.virtual_sources():
                self._check_source(src.file_name, src.dset_name, ds, where, key)
        elif ds.size and ds.id.get_space_status() != h5py.h5d.SPACE_STATUS_ALLOCATED:
            raise DataError(
                f"{where}: {key} has parts that were never written, which HDF5 would read as its fill value "
                f"{ds.fillvalue}; the file is incomplete (a recording that stopped early?): write {key} again "
                "in full, or leave the demo out with --demos"
            )
        return ds[()]

    def _check_source(self, name: str, dset: str, ds: h5py.Dataset, where: str, key: str) -> None:
        if "%b" in name or (name, dset) in self._sources_ok:  # %b: a pattern over many files
            return
        fill = f"{ds.fillvalue}"
        found = next((p for p in vds_source_candidates(self.path, name) if p.is_file() and h5py.is_hdf5(p)), None)
        if found is None:
            back = "there" if Path(name).is_absolute() else f"beside {self.path.name}"
            raise DataError(
                f"{where}: {key} is a virtual dataset whose source file {name!r} is missing (looked beside "
                f"{self.path.name} and in the working folder), which HDF5 would read as its fill value {fill}; "
                f"the file is incomplete: put {name} back {back}, or store {key} as a plain dataset, or leave "
                "the demo out with --demos"
            )
        with h5py.File(found, "r") as f:
            present = isinstance(f.get(dset), h5py.Dataset)
        if not present:
            raise DataError(
                f"{where}: {key} is a virtual dataset whose source dataset {dset!r} is missing from {found}, "
                f"which HDF5 would read as its fill value {fill}; the file is incomplete: restore {dset} in "
                f"{found.name}, or store {key} as a plain dataset, or leave the demo out with --demos"
            )
        self._sources_ok.add((name, dset))

    def close(self) -> None:
        if self._file.id.valid:
            self._file.close()


def _has(group: h5py.Group, name: str) -> bool:
    """``group`` has a link ``name``. Only the link is looked at: ``name in group`` resolves it,
    and resolving an external link in a writable file opens its target file writable."""
    return group.id.links.exists(name.encode())


def _replace(group: h5py.Group, name: str, data: np.ndarray) -> None:
    if _has(group, name):
        del group[name]  # removes the link only, never what it points to
    group.create_dataset(name, data=data)


def _own(src: h5py.File, dst: h5py.File, path: str, where: str) -> None:
    """Make object ``path`` of the writable copy ``dst``, about to be written into, part of ``dst``.

    ``path``'s parent must be part of ``dst`` already. A soft or external link at ``path`` is
    replaced by a copy of its object read through ``src`` (the source, opened read-only, so the
    link resolves as the reader resolved it), with the links inside it expanded too, so the
    output holds it whole; a virtual dataset by a plain one holding the values it reads.
    """
    parent, _, name = path.rpartition("/")
    group = dst[parent or "/"]
    if not _has(group, name):
        return
    if isinstance(group.get(name, getlink=True), h5py.HardLink):
        obj = group[name]  # in the copy itself: safe to open
        if not (isinstance(obj, h5py.Dataset) and obj.is_virtual):
            return
    obj = src.get(path)
    if obj is None:
        raise DataError(
            f"{where}: {path} is a link to a missing object or file; repair the file "
            "(an HDF5 external link to a missing file?) or leave the demo out with --demos"
        )
    del group[name]
    if isinstance(obj, h5py.Dataset) and obj.is_virtual:
        copy = group.create_dataset(name, data=obj[()], dtype=obj.dtype)
        copy.attrs.update(dict(obj.attrs))
    else:
        src.copy(obj, group, name, expand_soft=True, expand_external=True)


def write_annotation(demo: h5py.Group, ann: Annotation) -> None:
    """Write one demo's annotation into an open, writable robomimic demo group (in which
    ``actions`` and ``actions_original`` are datasets of the group's own file)."""
    t = demo["actions"].shape[0]
    if ann.length != t:
        raise DataError(f"annotation of {demo.name} covers {ann.length} steps, the demo has {t}")
    if ann.actions is not None:
        if not _has(demo, base.ORIGINAL_ACTIONS):
            demo.move("actions", base.ORIGINAL_ACTIONS)
        _replace(demo, "actions", ann.actions.astype(demo[base.ORIGINAL_ACTIONS].dtype))
    elif _has(demo, base.ORIGINAL_ACTIONS):  # input was relabeled by an earlier run: restore its originals
        del demo["actions"]
        demo.move(base.ORIGINAL_ACTIONS, "actions")
    _replace(demo, base.BOUNDARIES, ann.boundaries.astype(np.int64))
    for key, values in columns.step_columns(ann, t).items():
        _replace(demo, key, values)


@dataclass(frozen=True)
class Piece:
    """One demo of a dataset written by :func:`write_pieces`: steps ``indices`` of source demo
    ``source``, with these actions.

    Attributes:
        source: source demo name.
        indices: (n,) increasing int64 step indices into the source demo.
        actions: (n, Da) actions of the new demo (relabeled or the source's).
        weights: (n,) per-step sampling weights (written as ``s2i_weight``), or None.
    """

    source: str
    indices: np.ndarray
    actions: np.ndarray
    weights: np.ndarray | None = None


def _low_dim(group: h5py.Group) -> list[str]:
    """Keys of a demo's obs group worth copying: per-step low-dim arrays (no images)."""
    return [k for k, ds in group.items() if isinstance(ds, h5py.Dataset) and ds.ndim <= 2]


def write_pieces(
    source: Path, out: Path, pieces: Iterable[Piece], attrs: Mapping[str, object] | None = None
) -> tuple[int, int]:
    """Write ``pieces`` as ``demo_0 .. demo_{n-1}`` of a new robomimic file at ``out`` (atomically).

    Per-step datasets (``obs/*`` and ``next_obs/*`` of at most two dimensions, ``states``,
    ``rewards``, ``dones``) are indexed from the source demo; ``actions`` are the piece's, in the
    source's dtype. Each demo keeps its source demo's attributes, with ``num_samples`` and
    ``source_demo`` (where it came from) set; pieces with weights also get a per-step float32
    ``s2i_weight`` (all or none of them must have weights). ``data``'s attributes are the source's
    (``env_args`` among them) with ``total`` and then ``attrs`` set. Returns ``(demos, steps)``.
    """
    pieces = list(pieces)
    if not pieces:
        raise DataError(f"no pieces of {source} to write; a dataset needs at least one demo")
    if len({p.weights is None for p in pieces}) > 1:
        raise DataError("some pieces carry sampling weights and some do not; weight every piece or none")
    with h5py.File(source, "r") as src, atomic_path(Path(out)) as tmp, h5py.File(tmp, "w") as dst:
        sdata, data = src["data"], dst.create_group("data")
        for k, v in sdata.attrs.items():
            data.attrs[k] = v
        total = 0
        for i, p in enumerate(pieces):
            s, g = sdata[p.source], data.create_group(f"demo_{i}")
            idx = np.asarray(p.indices, dtype=np.int64)
            for k, v in s.attrs.items():
                g.attrs[k] = v
            g.attrs["num_samples"] = len(idx)
            g.attrs["source_demo"] = p.source
            g.create_dataset("actions", data=np.asarray(p.actions, dtype=s["actions"].dtype))
            if p.weights is not None:
                g.create_dataset(base.WEIGHT, data=np.asarray(p.weights, dtype=np.float32))
            for key in ("states", "rewards", "dones"):
                if key in s:
                    g.create_dataset(key, data=s[key][()][idx])
            for grp in ("obs", "next_obs"):
                if grp in s:
                    for key in _low_dim(s[grp]):
                        g.create_dataset(f"{grp}/{key}", data=s[grp][key][()][idx])
            total += len(idx)
        data.attrs["total"] = total
        for k, v in (attrs or {}).items():
            data.attrs[k] = v
    return len(pieces), total


class RobomimicFormat(base.DatasetFormat[RobomimicReader]):
    name = "robomimic"
    description = "robomimic HDF5 (data/demo_i, mask/)"
    writes_folder = False
    reader_type = RobomimicReader
    source_kind = "a robomimic HDF5 file"

    def detect(self, path: Path) -> bool:
        # Claim .hdf5/.h5 names even when the content is not HDF5, so the reader says what is wrong.
        path = Path(path)
        return path.is_file() and (path.suffix.lower() in (".hdf5", ".h5") or h5py.is_hdf5(path))

    def open(self, path: Path, keys: KeyMap = KeyMap()) -> RobomimicReader:
        return RobomimicReader(path, keys)

    def written_by_s2i(self, path: Path) -> bool:
        path = Path(path)
        if not path.is_file() or path.is_symlink() or not h5py.is_hdf5(path):
            return False
        try:
            with h5py.File(path, "r") as f:
                return isinstance(f.get("data"), h5py.Group) and "s2i" in f["data"].attrs
        except OSError:
            return False

    def write_into(
        self, source: RobomimicReader, tmp: Path, annotations: base.AnnotationStream, metadata: dict
    ) -> None:
        shutil.copyfile(source.path, tmp)
        src = small_metadata_cache(open_h5(source.path))  # resolves links as the reader did
        f = small_metadata_cache(h5py.File(tmp, "r+"))
        try:
            for group in ("data", "mask"):
                _own(src, f, group, str(source.path))
            for i, (name, ann) in enumerate(annotations, 1):  # one demo in memory at a time
                for path in (f"data/{name}", f"data/{name}/actions", f"data/{name}/{base.ORIGINAL_ACTIONS}"):
                    _own(src, f, path, f"{source.path}: {name}")
                write_annotation(f["data"][name], ann)
                if i % REOPEN_EVERY == 0:  # bounds HDF5's per-visited-object memory, as in the reader
                    f.close()
                    src.close()
                    src = small_metadata_cache(h5py.File(source.path, "r"))
                    f = small_metadata_cache(h5py.File(tmp, "r+"))
            masks = f.require_group("mask")
            for key, names in annotations.masks().items():
                _replace(masks, key, np.array(names, dtype="S"))
            # Always present: it marks the file as s2i's own, which --overwrite may replace.
            f["data"].attrs["s2i"] = json.dumps(metadata)
        finally:
            f.close()
            src.close()


base.register(RobomimicFormat())

__all__ = ["Piece", "RobomimicFormat", "RobomimicReader", "write_annotation", "write_pieces", "HIGH"]
