"""A trainer's resume folder as data: an artifact directory (``swingrl.artifacts``) of plain containers.

``OUT/checkpoint/`` is an artifact of kind ``swingrl-checkpoint``: ``artifact.json`` holds the checkpoint format,
the training config as a dict (:func:`config_to_dict`; :func:`config_from_dict` rebuilds the dataclass) and the
SHA-256 of every file; ``trainer.pt`` the networks, optimisers and sampling generator (torch state dicts);
``state.pt`` every other part's ``state_dict()`` — NumPy arrays stored as tensors (:func:`to_plain`), numbers,
strings, lists and dicts; ``metadata.json`` the provenance. Both ``.pt`` files are read with
``torch.load(weights_only=True)`` after their SHA-256 matched, so no code in a checkpoint folder ever runs, a
damaged file is refused, and renaming a class breaks no checkpoint.

A checkpoint is written to ``NAME.tmp`` and swapped in (the previous one renamed to ``NAME.old`` until the new
one is in place); the index is written last, so a folder with a complete index is a complete checkpoint.
:func:`recover` finishes a swap that a kill interrupted.
"""

from __future__ import annotations

import dataclasses
import shutil
import types
import typing
from pathlib import Path

import numpy as np
import torch

from swingrl import artifacts
from swingrl.runfiles import jsonable

KIND = "swingrl-checkpoint"  # the artifact kind
TRAINER_FILE, STATE_FILE = "trainer", "state"  # trainer.pt, state.pt
LEGACY_FILE = "state.pkl"  # the pickle of live objects that checkpoints of format 2 and before held


class CheckpointError(ValueError):
    """A checkpoint that is missing, partial, damaged, foreign or of another format: one line says which."""


# ------------------------------------------------------------------------------------------------- contents
def to_plain(obj, memo: dict | None = None):
    """``obj`` with every NumPy array as a tensor (same dtype and bits) and NumPy scalars as Python numbers; an
    array reached twice becomes one tensor (stored once). Anything but containers, numbers, strings and arrays is
    a TypeError: a live object never enters a checkpoint."""
    memo = {} if memo is None else memo
    if isinstance(obj, np.ndarray):
        if id(obj) not in memo:
            memo[id(obj)] = (obj, torch.from_numpy(np.array(obj, copy=True)))
        return memo[id(obj)][1]
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, dict):
        return {k: to_plain(v, memo) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_plain(v, memo) for v in obj)
    raise TypeError(f"a checkpoint holds plain data only, not a {type(obj).__name__}")


def from_plain(obj, memo: dict | None = None):
    """The inverse of :func:`to_plain`: every tensor back to a NumPy array (a shared one stays shared)."""
    memo = {} if memo is None else memo
    if isinstance(obj, torch.Tensor):
        if id(obj) not in memo:
            memo[id(obj)] = (obj, obj.numpy())
        return memo[id(obj)][1]
    if isinstance(obj, dict):
        return {k: from_plain(v, memo) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(from_plain(v, memo) for v in obj)
    return obj


def config_to_dict(config) -> dict:
    """A (nested) config dataclass as JSON data: tuples as lists, paths as strings."""
    return jsonable(dataclasses.asdict(config))


def config_from_dict(cls: type, data):
    """The dataclass ``cls`` rebuilt from :func:`config_to_dict`'s dict, nested dataclasses, tuples, paths and
    literals by the field types; a field ``cls`` lacks or a value of another shape is a ValueError."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} needs a dict, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no field {', '.join(unknown)}")
    try:
        return cls(**{k: _typed(hints[k], v, f"{cls.__name__}.{k}") for k, v in data.items()})
    except TypeError as err:
        raise ValueError(f"{cls.__name__}: {err}") from None


def _typed(hint, value, name: str):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return config_from_dict(hint, value)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is not type(None):
                try:
                    return _typed(arg, value, name)
                except (TypeError, ValueError):
                    continue
        raise ValueError(f"{name}: {value!r} is none of {hint}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{name}: {value!r} is not a sequence")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(args[0], v, name) for v in value)
        if len(args) != len(value):
            raise ValueError(f"{name}: {value!r} does not have {len(args)} entries")
        return tuple(_typed(a, v, name) for a, v in zip(args, value))
    if origin is typing.Literal:
        if value not in args:
            raise ValueError(f"{name}: {value!r} is not one of {args}")
        return value
    if hint is Path:
        return Path(value)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in (bool, int, float, str) and not isinstance(value, hint):
        raise ValueError(f"{name}: {value!r} is not a {hint.__name__}")
    return value


# ------------------------------------------------------------------------------------------------- folders
def _sibling(directory: Path, suffix: str) -> Path:
    return directory.with_name(f"{directory.name}.{suffix}")


def write(directory: Path, config: dict, trainer: dict, state: dict, metadata: dict) -> None:
    """Write a checkpoint to ``directory.tmp`` and swap it in; ``config`` goes into the index (JSON), ``trainer``
    (torch state dicts) and ``state`` (:func:`to_plain` data) into their files."""
    tmp, old = _sibling(directory, "tmp"), _sibling(directory, "old")
    shutil.rmtree(tmp, ignore_errors=True)
    artifacts.save(tmp, KIND, {TRAINER_FILE: trainer, STATE_FILE: state}, config, metadata)
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        directory.rename(old)
    tmp.rename(directory)  # a kill before this leaves NAME.old and a complete NAME.tmp: recover() takes the latter
    shutil.rmtree(old, ignore_errors=True)


def read(directory: Path) -> artifacts.Artifact:
    """The checkpoint in ``directory`` (its SHA-256 checked, its tensors read with ``weights_only=True``)."""
    directory = Path(directory)
    if not directory.exists():
        raise CheckpointError(f"{directory} does not exist")
    if not directory.is_dir():
        raise CheckpointError(f"{directory} is a file, not a checkpoint folder")
    if not (directory / artifacts.INDEX_FILE).exists():
        if (directory / LEGACY_FILE).exists():
            raise CheckpointError(f"{directory} was written by an older swingrl (format 2 or before, {LEGACY_FILE}), "
                                  "which this one does not read: it never unpickles a checkpoint; resume it with the "
                                  "swingrl that wrote it, or start a new run")
        raise CheckpointError(f"{directory} holds no checkpoint ({artifacts.INDEX_FILE} is missing: an unfinished "
                              "write, or not a checkpoint folder)")
    try:
        checkpoint = artifacts.load(directory, KIND, tensors="torch")
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint {directory} is damaged or foreign: {err}") from None
    if set(checkpoint.weights) != {TRAINER_FILE, STATE_FILE}:
        raise CheckpointError(f"checkpoint {directory} lists {', '.join(sorted(checkpoint.weights))}, not "
                              f"{TRAINER_FILE}.pt and {STATE_FILE}.pt")
    return checkpoint


def complete(directory: Path) -> bool:
    """Whether ``directory`` holds a whole checkpoint: an index of this kind whose every file matches its SHA-256."""
    try:
        index = artifacts.read_json(directory / artifacts.INDEX_FILE)
        files = [directory / entry["file"] for entry in index["weights"].values()]
        return (index.get("kind") == KIND and bool(files)
                and all(artifacts.sha256(f) == e["sha256"] for f, e in zip(files, index["weights"].values())))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False


def resumable(directory: Path) -> bool:
    """Whether there is a checkpoint to resume: ``directory``, or a complete one a kill left beside it."""
    return directory.exists() or complete(_sibling(directory, "tmp")) or complete(_sibling(directory, "old"))


def leftovers(directory: Path) -> list[Path]:
    """The ``NAME.tmp`` / ``NAME.old`` folders beside ``directory``."""
    return [p for p in (_sibling(directory, "tmp"), _sibling(directory, "old")) if p.exists()]


def recover(directory: Path) -> str | None:
    """Finish the swap of :func:`write` that a kill interrupted; a line saying what was done, or None.

    With ``directory`` in place the leftovers are an unfinished write (``.tmp``) or the previous checkpoint
    (``.old``): removed. Without it the newest complete one becomes ``directory`` — ``.tmp`` when the kill came
    between the two renames, else ``.old``; a partial one (no index, or a file that does not match it) never does
    and is left where it is."""
    tmp, old = _sibling(directory, "tmp"), _sibling(directory, "old")
    if directory.exists():
        for leftover in (tmp, old):
            shutil.rmtree(leftover, ignore_errors=True)
        return None
    for candidate in (tmp, old):
        if complete(candidate):
            candidate.rename(directory)
            for leftover in (tmp, old):
                shutil.rmtree(leftover, ignore_errors=True)
            return f"recovered {directory} from {candidate.name}, which a kill while checkpointing left complete"
    return None
