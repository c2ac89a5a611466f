"""The whole S2I flow: segment -> select -> optimize -> write (paper, Fig. 2).

:func:`run` is four steps: :func:`check_inputs` reads and validates every mixed demo (so bad data
fails before minutes of training), :func:`fit_selector` fits the segment model on the expert
segments D*_s (the only global step), :func:`annotate` streams the mixed demos through the
per-episode work (:mod:`s2i.annotate`, in this process or a pool, :mod:`s2i.engine`), and the
format's writer consumes that stream, so one demo at a time is in memory. Everything is written
into a staging folder and committed at the end, both outputs or neither.
"""

from __future__ import annotations

import json
import tempfile
import time
import warnings
from collections.abc import Generator, Iterable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING, cast

from s2i.annotate import (  # noqa: F401  (RunConfig, annotate_episode, ...: the pipeline's public names)
    EpisodeWork,
    RunConfig,
    Tally,
    action_type_of,
    annotate_episode,
    expert_segments,
    optimized_segments,
    pose_parts,
    utilization,
)
from s2i.configfile import config_text
from s2i.engine import Engine, map_episodes
from s2i.episode import Annotation, KeyMap, Segment
from s2i.errors import ConfigError, DataError, MissingDependencyError, OutputError, S2IError, S2IWarning
from s2i.formats import DatasetReader, get_format, open_dataset
from s2i.io import check_output_path, commit, deferred_signals, output_lock, remove
from s2i.optimization import OptimizationConfig
from s2i.outputs import (  # noqa: F401  (re-exported: the run folder's helpers)
    RUN_MARKER,
    LabelTally,
    RunRecords,
    claim_dataset_output,
    claim_run_dir,
    is_run_dir,
    run_dir_for,
    run_dir_refusal,
    training_state_path,
    write_json,
)
from s2i.segmentation import SegmentationConfig, segment_episode, segments_of
from s2i.selection.labels import NO_LABEL, Label, check_labels, labels_json, read_labels, segment_labels

if TYPE_CHECKING:  # torch is an optional dependency, imported only when selection runs
    from s2i.selection import SegmentSelector, SelectionConfig


def check_inputs(
    reader: DatasetReader,
    format: str,
    names: Sequence[str],
    config: OptimizationConfig,
    engine: Engine | int = 1,
    progress: bool = False,
) -> tuple[str, int]:
    """Read and validate every episode in ``names`` before any work, so bad input fails at once.

    Each episode is checked on load (:func:`s2i.episode.validate_episode`); the action width must
    be the same in every episode and hold ``config``'s position/rotation/gripper dimensions, and
    every episode must have an orientation and a gripper state if and only if the first has.

    Returns:
        The action type (``config``'s, or guessed from the first episode) and the action width.

    Raises:
        DataError: the first problem found, naming the episode.
    """
    if not names:
        raise DataError(f"{reader.path}: no episodes selected; check --demos")
    first = reader.load(names[0])
    width = first.actions.shape[1]
    config.check_action_width(width, f"{reader.path}: {names[0]}")
    work = EpisodeWork(
        str(reader.path), format, reader.keys, "check", width=width, first=names[0], pose=pose_parts(first)
    )
    for _ in map_episodes(work, names[1:], engine, reader=reader, description="check inputs", progress=progress):
        pass
    return action_type_of(first, config), width


def fit_selector(
    segments: Sequence[Segment],
    config: SelectionConfig,
    checkpoint: Path | None = None,
    progress: bool = False,
    unlabeled: Iterable[Sequence[Segment]] | None = None,
    labeled: Sequence[tuple[Segment, int]] = (),
) -> SegmentSelector:
    """The segment model fitted on the expert segments D*_s (section III-C), and on the segments
    a person labeled (``labeled``, see :meth:`SegmentSelector.fit`).

    With ``checkpoint``: loaded from it if it exists (its configuration must equal ``config``),
    else trained with resumable state beside it (:func:`training_state_path`) and saved there.
    ``unlabeled``: the judged demos' segments, one demo at a time, for ``config.self_training``.
    """
    from s2i.selection import SegmentSelector
    from s2i.selection.selector import round_two_checkpoint

    if checkpoint is None:  # nothing of training outlives the run
        return SegmentSelector(config).fit(segments, progress=progress, unlabeled=unlabeled, labeled=labeled)
    if checkpoint.exists():
        return SegmentSelector.load(checkpoint, config=config)
    # Resumable training where the user asked for it: its state sits beside the model's path. One
    # process trains into it at a time, and a killed one's temporaries go with the next.
    state = training_state_path(checkpoint)
    with output_lock(checkpoint, also=(state, round_two_checkpoint(state))):
        if checkpoint.exists():  # saved by a process that held the lock a moment ago
            return SegmentSelector.load(checkpoint, config=config)
        selector = SegmentSelector(config).fit(
            segments, checkpoint=state, progress=progress, unlabeled=unlabeled, labeled=labeled
        )
        selector.save(checkpoint)
        state.unlink(missing_ok=True)
        round_two_checkpoint(state).unlink(missing_ok=True)
    return selector


def labeled_segments(
    reader: DatasetReader, labels: Sequence[Label], names: Sequence[str], config: SegmentationConfig, where: str
) -> list[tuple[Segment, int]]:
    """The segments (III-B) that a person's ``labels`` mark, with their label, read from the
    labeled demos of ``names``; refuses a label of another demo or past its demo's end, and
    warns about an entry that marks no segment (it holds no segment's majority of steps)."""
    known = set(names)
    for i, lab in enumerate(labels):
        if lab.demo not in known:
            raise DataError(
                f"{where}: labels[{i}] names demo {lab.demo!r}, which this run does not process "
                "(a demo of MIXED, inside --demos if given)"
            )
    out: list[tuple[Segment, int]] = []
    for demo in dict.fromkeys(lab.demo for lab in labels):
        ep = reader.load(demo)
        mine = [lab for lab in labels if lab.demo == demo]
        check_labels(mine, {demo: ep.length}, where)
        b = segment_episode(ep, config)
        marked = segment_labels(b, mine)
        out += [(s, int(q)) for s, q in zip(segments_of(ep, b), marked) if q != NO_LABEL]
        for lab in mine:
            if (segment_labels(b, [lab]) == NO_LABEL).all():
                warnings.warn(
                    f"{where}: the label of steps [{lab.start}, {lab.end}) of {demo} holds more than half "
                    "of no segment, so it marks none; widen it to cover the segment you mean",
                    S2IWarning,
                    stacklevel=3,
                )
    return out


def previous_qualities(label_file: Path | None) -> dict[tuple[str, int, int], int] | None:
    """``{(demo, start, stop): quality}`` of the run whose folder holds ``label_file``
    (``RUN_DIR/labels.json`` beside its ``summary.json``), or None."""
    summary = None if label_file is None else label_file.parent / "summary.json"
    if summary is None or not summary.is_file():
        return None
    try:
        demos = json.loads(summary.read_text()).get("demos", [])
        return {(d["name"], int(s["start"]), int(s["stop"])): int(s["quality"]) for d in demos for s in d["segments"]}
    except (ValueError, KeyError, TypeError, AttributeError):
        return None  # not a run's summary: nothing to compare with


class DemoSegments:
    """The segments (III-B) of each demo in ``names``, one demo at a time, read when iterated:
    self-training's unlabeled set, streamed. Sized, so that its pass shows a progress bar."""

    def __init__(self, reader: DatasetReader, names: Sequence[str], config: SegmentationConfig) -> None:
        self.reader, self.names, self.config = reader, list(names), config

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[list[Segment]]:
        for ep in self.reader.episodes(self.names):
            yield segments_of(ep, segment_episode(ep, self.config))


def annotate(
    work: EpisodeWork,
    names: Sequence[str],
    engine: Engine | int,
    reader: DatasetReader,
    selector: SegmentSelector | None = None,
    records: RunRecords | None = None,
    timings: dict[str, float] | None = None,
    description: str = "",
    progress: bool = False,
) -> Generator[tuple[str, Annotation], None, None]:
    """(name, annotation) of every episode in ``names``, in order, produced as the consumer (a
    writer) asks for them; each is added to ``records`` first. ``timings["annotate"]`` adds up the
    seconds spent producing them."""
    results = map_episodes(
        work, names, engine, reader=reader, selector=selector, description=description, progress=progress
    )
    spent = 0.0
    try:
        while True:
            t0 = time.perf_counter()
            res = next(results, None)
            spent += time.perf_counter() - t0
            if res is None:
                return
            if res.annotation is None:  # only ``check`` work annotates nothing
                raise ConfigError(f"annotate() was given {work.step!r} work, which produces no annotations")
            if records is not None:
                records.add(res.name, res.annotation, res.judged)
            yield res.name, res.annotation
    finally:
        results.close()
        if timings is not None:
            timings["annotate"] = spent


def run(
    mixed: Path | str,
    out: Path | str,
    expert: Path | str | None = None,
    expert_demos: str | Sequence[str] | None = None,
    config: RunConfig = RunConfig(),
    format: str | None = None,
    keys: KeyMap = KeyMap(),
    demos: str | Sequence[str] | None = None,
    overwrite: bool = False,
    report: bool = True,
    checkpoint: Path | None = None,
    labels: Path | str | Sequence[Label] | None = None,
    queries: int = 0,
    progress: bool = True,
    workers: int | None = 1,
    engine: str = "local",
    ray_address: str | None = None,
) -> dict:
    """Run S2I on ``mixed`` and write the processed dataset to ``out``.

    Dataset and run folder are written to a hidden staging folder beside ``out`` and moved
    into place together at the end (both or neither, SIGINT/SIGTERM/SIGHUP held back meanwhile); any
    failure or interrupt removes the staging folder. Every input demo is loaded (validated)
    before training, so bad data fails at once.

    Args:
        mixed: the mixed-quality dataset D.
        out: the new dataset (same format as ``mixed``); a string ending in '/' names a folder.
        expert: a separate dataset holding the expert demos D*; None means they are in ``mixed``.
        expert_demos: demo names (list or comma-separated) or a filter key selecting D* inside
            ``expert`` (or ``mixed``); None = every demo of ``expert``.
        config: stage options; ``config.selection`` None means the selection defaults.
        demos: restrict processing to these demos of ``mixed`` (names or a filter key).
        overwrite: replace an existing ``out`` that is a dataset of the same format written by
            s2i, and an existing run folder that s2i wrote for ``out`` (it holds
            :data:`RUN_MARKER`), each only while it holds nothing s2i did not write.
        checkpoint: a segment model file to reuse: loaded instead of training if it exists (its
            configuration must equal ``config.selection``), else the trained model is saved
            there as soon as training ends, and until then the per-epoch training state sits
            at :func:`training_state_path` (resumed from by a rerun). Without it nothing of
            training outlives the run. The model is always saved as ``<run dir>/model.pt`` too.
        labels: a person's labels of some segments: a labels file (:mod:`s2i.selection.labels`)
            or its entries. The segments they mark keep their label and are evidence for the
            vote on the others. A labels file inside a run folder (``RUN_DIR/labels.json``)
            also says which votes of that run they changed (the summary's ``labels``). The run
            folder keeps them as ``labels.json``.
        queries: write ``<run dir>/queries.json``: the this many segments whose labels the vote
            needs most (:func:`s2i.review.queries.next_queries`), none of them labeled already.
        workers: processes over episode shards (:func:`s2i.engine.resolve_workers`; None = the
            machine's cores for large datasets); the output is the same for any count.
        engine: ``local`` (this machine) or ``ray`` (Ray tasks; ``ray_address`` joins a cluster,
            None starts a local one): :class:`s2i.engine.Engine`.

    Returns:
        The run summary, as in ``<run dir>/summary.json`` but without the per-demo records
        (``demos``), which stay in that file so memory does not grow with the dataset.
    """
    from s2i.selection import SelectionConfig

    try:
        from s2i.selection import SegmentSelector  # noqa: F401  (optional dependency: torch)
    except ImportError as exc:
        raise MissingDependencyError(
            f"s2i run needs the segment model's dependencies ({exc}): pip install 's2i[select]'"
        ) from exc

    mixed = Path(mixed).resolve()
    expert_path = Path(expert).resolve() if expert is not None else mixed
    if expert is None and expert_demos is None:
        raise ConfigError(
            "give the expert demos: a separate dataset (--expert) or their names / filter key (--expert-demos)"
        )
    selection = config.selection if config.selection is not None else SelectionConfig()
    if config.selection is None:
        config = replace(config, selection=selection)
    fmt = get_format(format, mixed)
    ckpt = Path(checkpoint).expanduser().resolve() if checkpoint is not None else None
    inputs: tuple[Path, ...] = (mixed, expert_path)
    label_file = Path(labels).resolve() if isinstance(labels, (str, Path)) else None
    if label_file is not None:
        inputs += (label_file,)
    user_labels = (
        read_labels(label_file) if label_file is not None else list(cast("Sequence[Label]", labels or ()))
    )  # a bad file fails first
    if ckpt is not None:
        from s2i.selection.selector import round_two_checkpoint

        inputs += (ckpt, training_state_path(ckpt), round_two_checkpoint(training_state_path(ckpt)))
    if ckpt is not None and ckpt.is_dir():
        raise ConfigError(
            f"--checkpoint {ckpt} is a folder; give the model file's path, e.g. {ckpt / 'model.pt'} "
            "(loaded if it exists, else trained and saved there)"
        )
    if ckpt is not None and labels:
        raise ConfigError(
            "give --checkpoint or --labels, not both: a saved segment model does not record the labels "
            "it was fitted with, so it cannot be reused for a fit with labels"
        )
    if ckpt is not None and not ckpt.exists() and not ckpt.parent.is_dir():
        raise OutputError(f"checkpoint folder {ckpt.parent} does not exist; create it first")
    timings: dict[str, float] = {}
    eng = Engine(workers, engine, ray_address)
    with ExitStack() as stack:
        out = stack.enter_context(claim_dataset_output(out, fmt, inputs, overwrite))
        run_dir = stack.enter_context(claim_run_dir(out, inputs, overwrite))
        staging = _staging_folder(out)
        stack.callback(_remove_deferred, staging)
        staged_out, staged_run = staging / out.name, staging / run_dir.name

        reader = stack.enter_context(open_dataset(mixed, fmt.name, keys))
        names = reader.resolve_names(demos)
        eng = eng.resolved(len(names))
        # Validate every input before the minutes of training.
        action_type, width = check_inputs(reader, fmt.name, names, config.optimization, eng, progress)
        labeled = labeled_segments(reader, user_labels, names, config.segmentation, str(label_file or "labels"))

        t0 = time.perf_counter()
        ex_reader = stack.enter_context(open_dataset(expert_path, None, keys)) if expert is not None else reader
        ex_names = ex_reader.resolve_names(expert_demos, "--expert-demos")
        if not ex_names:
            raise DataError("the expert set is empty; name at least one expert demo")
        _check_expert_set(ex_names, names, same_file=expert_path == mixed)
        if expert is not None:
            _check_expert_task(ex_reader, reader)
        ex_segments = expert_segments(ex_reader.episodes(ex_names), config.segmentation)
        timings["segmentation_expert"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        unlabeled = None
        if selection.self_training is not None:
            # The expert demos are references already; only the rest are candidates.
            own = set(ex_names) if expert_path == mixed else set()
            unlabeled = DemoSegments(reader, [n for n in names if n not in own], config.segmentation)
        selector = fit_selector(ex_segments, selection, ckpt, progress, unlabeled, labeled)
        del ex_segments, unlabeled
        timings["selection_fit"] = time.perf_counter() - t0

        staged_run.mkdir()
        model = selector.save(staged_run / "model.pt")  # also what the workers load: shared once
        label_tally = None
        if user_labels:
            by_demo: dict[str, list[Label]] = {}
            for lab in user_labels:
                by_demo.setdefault(lab.demo, []).append(lab)
            label_tally = LabelTally(by_demo, selection.delta_c, previous_qualities(label_file))
            (staged_run / "labels.json").write_text(labels_json(user_labels))
        records = RunRecords(staged_run, selector, names, config.optimize, label_tally)
        stack.callback(records.close)
        work = EpisodeWork(
            str(mixed),
            fmt.name,
            keys,
            "run",
            config,
            action_type,
            width,
            names[0],
            model=str(model),
            labels=tuple(user_labels),
        )
        stream = annotate(work, names, eng, reader, selector, records, timings, "segment, select, optimize", progress)
        metadata = {"s2i_version": _version(), "config": config.to_dict(), "action_type": action_type}
        if user_labels:  # the segments they mark are the summary's segments with source "user"
            metadata["labels"] = [lab.to_dict() for lab in user_labels]
        t0 = time.perf_counter()
        fmt.write(reader, staged_out, stream, metadata)
        stream.close()  # the stream's cleanup records its time (a writer need not exhaust it)
        timings["segment_select_optimize"] = timings.pop("annotate")
        timings["write"] = time.perf_counter() - t0 - timings["segment_select_optimize"]

        summary = _summary(mixed, out, fmt.name, expert_path, ex_names, config, records.tally, timings, action_type)
        if label_tally is not None:
            summary["labels"] = {**label_tally.summary(), "file": None if label_file is None else str(label_file)}
        summary["self_training_references"] = selector.references_
        tail = {"keys": asdict(keys)}
        write_json(staged_run / RUN_MARKER, {"s2i_version": _version(), "output": str(out)})
        run_inputs = {
            "mixed": mixed,
            "out": out,
            "expert": expert_path if expert is not None else None,
            "labels": run_dir / "labels.json" if user_labels else None,
            "expert_demos": list(ex_names),
            "format": fmt.name,
            "demos": demos if isinstance(demos, str) or demos is None else list(demos),
            "optimize": config.optimize,
        }
        # "" keeps a key that is off (None) off when the file is read back, where a missing one means the default.
        key_table = {k: ("" if v is None else v) for k, v in asdict(keys).items() if k != "required"}
        (staged_run / "config.toml").write_text(
            config_text(
                run_inputs,
                key_table,
                {
                    "segmentation": config.segmentation,
                    "selection": config.selection,
                    "optimization": config.optimization,
                },
            )
        )
        records.finish(summary, tail)
        if queries:
            from s2i.review.queries import next_queries, write_queries

            write_queries(staged_run, next_queries(staged_run, queries))
        if report:
            _draw_report(staged_run, staged_out, run_dir)
        # Asked again: a file of the user's may have been put into an old output meanwhile.
        check_output_path(
            out, inputs, overwrite, directory=fmt.writes_folder, owned=fmt.written_by_s2i, refuse=fmt.overwrite_refusal
        )
        check_output_path(
            run_dir, inputs, overwrite, directory=True, owned=is_run_dir, refuse=lambda path: run_dir_refusal(path, out)
        )
        commit([(staged_out, out), (staged_run, run_dir)])
    return {**summary, **tail}


def _draw_report(staged_run: Path, staged_out: Path, run_dir: Path) -> None:
    """Write the report into the staged run folder. The report comes after all the work: a
    failure to draw it (a bug, a name a figure cannot show) is a warning, and the dataset and
    run folder are written without it, for ``s2i report`` to draw once the cause is fixed."""
    from s2i.report import write_report

    try:
        write_report(staged_run, dataset=staged_out)
    except S2IError:
        raise
    except Exception as exc:  # noqa: BLE001 - anything else must not lose the run
        text = " ".join(str(exc).split())
        warnings.warn(
            f"the report could not be drawn ({type(exc).__name__}: {text[:200]}); the dataset and the run folder "
            f"are written without it: draw it later with s2i report {run_dir}",
            S2IWarning,
            stacklevel=2,
        )


#: More expert demos than this is no longer "a handful" (the paper uses 3).
MAX_EXPERTS = 10


def _check_expert_set(ex_names: Sequence[str], names: Sequence[str], same_file: bool) -> None:
    """Warn when D* does not look like a handful of expert demos apart from the data it judges."""
    if same_file and set(names) <= set(ex_names):
        warnings.warn(
            f"every demo being processed ({len(names)}) is also an expert demo, so S2I judges the data against "
            "itself and will call most of it high quality; give a handful (paper: 3) of your best demos with "
            "--expert-demos (names or a filter key) or --expert (a separate file)",
            S2IWarning,
            stacklevel=3,
        )
    elif len(ex_names) > MAX_EXPERTS:
        warnings.warn(
            f"the expert set holds {len(ex_names)} demos; S2I is meant to use a handful (paper: 3) of the best "
            "demos as D*: pass fewer with --expert-demos if these are not all expert quality",
            S2IWarning,
            stacklevel=3,
        )


def _env_name(reader: DatasetReader) -> str | None:
    """The task a dataset records (robomimic ``data.attrs["env_args"]["env_name"]``), or None."""
    try:
        env = getattr(reader, "env_args", None)
    except (ValueError, TypeError):  # env_args that are not JSON: nothing to compare
        return None
    name = env.get("env_name") if isinstance(env, dict) else None
    return str(name) if name is not None else None


def _check_expert_task(ex_reader: DatasetReader, reader: DatasetReader) -> None:
    """Warn when the expert file records another task than the mixed one: D* of another task
    judges every segment of this one by the wrong standard."""
    ex_env, env = _env_name(ex_reader), _env_name(reader)
    if ex_env is not None and env is not None and ex_env != env:
        warnings.warn(
            f"the expert demos are of another task: {ex_reader.path} has env_args env_name {ex_env!r}, "
            f"{reader.path} has {env!r}; S2I judges the mixed demos against the experts' segments, so give expert "
            "demos of the same task (--expert), or ignore this if only the name differs",
            S2IWarning,
            stacklevel=3,
        )


def _staging_folder(out: Path) -> Path:
    try:
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".s2i-tmp", dir=out.parent))
    except OSError as exc:
        raise OutputError(f"cannot write in {out.parent}: {exc.strerror}; choose another output path") from exc


def _remove_deferred(path: Path) -> None:
    with deferred_signals():  # a second Ctrl-C must not leave half a staging folder behind
        remove(path)


def _version() -> str:
    from s2i import __version__

    return __version__


def _summary(mixed, out, fmt, expert, ex_names, config, tally: Tally, timings, action_type) -> dict:
    """``summary.json`` up to its per-demo records (which :class:`RunRecords` streams after it)."""
    return {
        "input": str(mixed),
        "output": str(out),
        "format": fmt,
        "expert": str(expert),
        "expert_demos": list(ex_names),
        "action_type": action_type,
        "config": config.to_dict(),
        "counts": tally.counts(),
        "high_share": tally.high_share,
        "utilization": tally.utilization,
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }
