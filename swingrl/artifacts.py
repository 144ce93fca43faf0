"""One directory format for every learned artifact: the world model, the residual policy, a trainer's checkpoint.

A directory holds

* ``artifact.json`` — ``{"format": "swingrl-artifact", "version": 1, "kind": KIND, "config": {...},
  "weights": {NAME: {"file": "NAME.pt", "sha256": HEX}}}``: what it is, how to rebuild it, and the checksum of
  every weights file;
* ``NAME.pt`` per network — a torch state dict (``torch.save``), read back only after its SHA-256 matched, so a
  damaged or swapped file is an error, not a wrong model, and never by running pickled code: as NumPy arrays by
  ``swingrl.state_dicts`` (no torch needed: the deployed controller) or, for training, as tensors by
  ``torch.load(weights_only=True)``;
* ``normalisation.json`` — the fixed input/output scales the networks were trained with (optional);
* ``metadata.json`` — provenance: the command line, the git commit, the library versions
  (``swingrl.versions.environment()``), the creation time, plus what the trainer adds (seed, steps, losses).

``save``/``load`` know nothing about any network: the owner of a kind (``swingrl.agents.world_model`` for
``"world-model"``) builds its modules from ``config`` and loads the state dicts into them.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import re
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from swingrl import state_dicts

FORMAT = "swingrl-artifact"
VERSION = 1
INDEX_FILE = "artifact.json"
NORMALISATION_FILE = "normalisation.json"
METADATA_FILE = "metadata.json"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
REPOSITORY_ROOT = Path(__file__).resolve().parents[1]  # the checkout this package runs from
SHIPPED_CHECKPOINTS = REPOSITORY_ROOT / "checkpoints"  # the trained artifacts the repository ships


@dataclass(frozen=True)
class Artifact:
    weights: dict[str, dict]  # network name -> state dict (NumPy arrays, or torch tensors: ``load``'s ``tensors``)
    config: dict  # as given to save()
    metadata: dict
    normalisation: dict | None
    kind: str = ""


def git_commit(cwd: Path | None = None) -> str:
    """HEAD of the repository holding this package, with "-dirty" for uncommitted tracked changes."""
    cwd = cwd or Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=cwd).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, check=True, cwd=cwd).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def program_name(argv0: str) -> str:
    """The command as a user types it: ``python -m swingrl.cli`` runs the ``swingrl`` entry point."""
    path = Path(argv0)
    if path.name == "cli.py" and path.resolve().parent == Path(__file__).resolve().parent:
        return "swingrl"
    return path.name


def provenance() -> dict:
    """Command, commit, versions and time of the current process: the base of every artifact's metadata."""
    from swingrl.versions import environment

    return {"command": shlex.join([program_name(sys.argv[0]), *sys.argv[1:]]), "git_commit": git_commit(),
            "versions": environment(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def save(directory: str | Path, kind: str, weights: dict[str, dict], config: dict, metadata: dict,
         normalisation: dict | None = None) -> Path:
    """Write an artifact directory. ``metadata`` is merged over :func:`provenance` (given keys win)."""
    import torch

    if not weights:
        raise ValueError("an artifact needs at least one weights entry")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    index = {"format": FORMAT, "version": VERSION, "kind": kind, "config": config, "weights": {}}
    for name, state_dict in weights.items():
        if not _NAME.match(name):
            raise ValueError(f"weights name {name!r} must be letters, digits, '_' or '-' (it names a file)")
        path = out / f"{name}.pt"
        torch.save(state_dict, path)
        index["weights"][name] = {"file": path.name, "sha256": sha256(path)}
    _write_json(out / METADATA_FILE, {**provenance(), **metadata})
    if normalisation is not None:
        _write_json(out / NORMALISATION_FILE, normalisation)
    else:
        (out / NORMALISATION_FILE).unlink(missing_ok=True)
    _write_json(out / INDEX_FILE, index)  # last: a directory without its index is not an artifact yet
    return out


def load(directory: str | Path, kind: str, tensors: Literal["numpy", "torch"] = "numpy") -> Artifact:
    """Read an artifact of ``kind``, its weights as NumPy arrays (no torch needed) or as torch tensors; anything
    foreign, damaged or of another kind is a clear error."""
    if tensors not in ("numpy", "torch"):
        raise ValueError(f"tensors must be 'numpy' or 'torch', got {tensors!r}")
    path = Path(directory)
    if not path.is_dir():
        raise FileNotFoundError(f"artifact {path} is not a directory")
    index = read_json(path / INDEX_FILE)
    if index.get("format") != FORMAT or index.get("version") != VERSION:
        raise ValueError(f"{path / INDEX_FILE} is not a {FORMAT} v{VERSION} index "
                         f"(format={index.get('format')!r}, version={index.get('version')!r})")
    if index.get("kind") != kind:
        raise ValueError(f"{path} holds a {index.get('kind')!r} artifact, not a {kind!r} one")
    entries = index.get("weights")
    if not isinstance(entries, dict) or not entries or not isinstance(index.get("config"), dict):
        raise ValueError(f"{path / INDEX_FILE} lists no weights or has no config")
    weights = {}
    for name, entry in entries.items():
        file = path / str(entry.get("file", ""))
        if not file.is_file() or file.parent != path:
            raise FileNotFoundError(f"{file} is missing")
        if sha256(file) != entry.get("sha256"):  # also catches damage a torch.load would not notice
            raise ValueError(f"{file} does not match the SHA-256 recorded in {INDEX_FILE}: the file is damaged "
                             f"or was replaced")
        weights[name] = _read_weights(file, tensors)
    normalisation = read_json(path / NORMALISATION_FILE) if (path / NORMALISATION_FILE).exists() else None
    metadata = read_json(path / METADATA_FILE) if (path / METADATA_FILE).exists() else {}
    return Artifact(weights, index["config"], metadata, normalisation, kind)


def _read_weights(file: Path, tensors: str):
    if tensors == "numpy":
        weights = state_dicts.read(file)  # a StateDictError is a ValueError that names the file
    else:
        import torch

        try:
            weights = torch.load(file, map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError) as err:
            raise ValueError(f"{file} is not a readable torch state dict ({type(err).__name__})") from None
    if not isinstance(weights, dict):
        raise ValueError(f"{file} holds a {type(weights).__name__}, not a state dict")
    return weights


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing; an artifact directory holds {INDEX_FILE}, the weights files "
                                f"it lists, {METADATA_FILE} and optionally {NORMALISATION_FILE}")
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a JSON object")
    return data


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")
