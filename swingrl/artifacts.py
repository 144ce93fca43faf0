"""One artifact directory format (placeholder until the house refactor lands its module with the same API)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import torch

from swingrl.versions import environment


@dataclass(frozen=True)
class Artifact:
    weights: dict
    config: dict
    metadata: dict
    normalisation: dict | None


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save(directory, kind: str, weights: dict, config: dict, metadata: dict, normalisation: dict | None = None) -> Path:
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    digests = {}
    for name, state in weights.items():
        torch.save(state, out / f"{name}.pt")
        digests[name] = _sha(out / f"{name}.pt")
    (out / "config.json").write_text(json.dumps({"format": kind, "weights_sha256": digests, **config}, indent=2))
    if normalisation is not None:
        (out / "normalisation.json").write_text(json.dumps(normalisation, indent=2))
    (out / "metadata.json").write_text(json.dumps({"format": kind, **metadata, "versions": environment()}, indent=2))
    return out


def load(directory, kind: str) -> Artifact:
    path = Path(directory)
    config = json.loads((path / "config.json").read_text())
    if config.get("format") != kind:
        raise ValueError(f"{path} is not a {kind} artifact")
    weights = {}
    for name, digest in config["weights_sha256"].items():
        if _sha(path / f"{name}.pt") != digest:
            raise ValueError(f"{path / name}.pt does not match its recorded SHA-256")
        weights[name] = torch.load(path / f"{name}.pt", map_location="cpu", weights_only=True)
    norm = path / "normalisation.json"
    return Artifact(weights, config, json.loads((path / "metadata.json").read_text()),
                    json.loads(norm.read_text()) if norm.exists() else None)
