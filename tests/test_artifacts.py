"""swingrl.artifacts: one directory format, checked by SHA-256, loaded without unpickling code."""

from __future__ import annotations

import json

import pytest
import torch

from swingrl import artifacts
from swingrl.agents.methods import SHIPPED_CHECKPOINTS


def small_weights() -> dict[str, dict]:
    torch.manual_seed(0)
    return {"actor": torch.nn.Linear(3, 2).state_dict(), "critic": torch.nn.Linear(4, 1).state_dict()}


def test_round_trip_keeps_weights_config_normalisation_and_provenance(tmp_path):
    weights = small_weights()
    artifacts.save(tmp_path / "a", "policy", weights, {"hidden": 8}, {"seed": 3}, {"scale": [1.0, 2.0]})
    art = artifacts.load(tmp_path / "a", "policy")
    assert set(art.weights) == {"actor", "critic"}
    for name, sd in weights.items():
        assert all(torch.equal(sd[k], art.weights[name][k]) for k in sd)
    assert art.config == {"hidden": 8} and art.normalisation == {"scale": [1.0, 2.0]}
    assert art.metadata["seed"] == 3
    for key in ("command", "git_commit", "versions", "created"):
        assert key in art.metadata
    assert art.metadata["versions"]["torch"] == torch.__version__
    artifacts.save(tmp_path / "b", "policy", weights, {}, {})
    assert artifacts.load(tmp_path / "b", "policy").normalisation is None


def test_damaged_swapped_foreign_or_unsafe_files_are_refused(tmp_path):
    path = artifacts.save(tmp_path / "a", "policy", small_weights(), {}, {})
    with pytest.raises(ValueError, match="not a 'world-model' one"):
        artifacts.load(path, "world-model")
    good = (path / "actor.pt").read_bytes()
    (path / "actor.pt").write_bytes(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(ValueError, match="damaged or was replaced"):
        artifacts.load(path, "policy")

    class Exploit:  # a pickle that would run code when unpickled
        def __reduce__(self):
            return (print, ("code ran",))

    torch.save({"weight": Exploit()}, path / "actor.pt")
    index = json.loads((path / "artifact.json").read_text())
    index["weights"]["actor"]["sha256"] = artifacts.sha256(path / "actor.pt")  # even with a matching checksum
    (path / "artifact.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match="not a readable torch state dict"):
        artifacts.load(path, "policy")
    (path / "artifact.json").unlink()
    with pytest.raises(FileNotFoundError):
        artifacts.load(path, "policy")
    with pytest.raises(ValueError, match="names a file"):
        artifacts.save(tmp_path / "c", "policy", {"../x": {}}, {}, {})


def test_the_shipped_world_model_is_an_artifact():
    art = artifacts.load(SHIPPED_CHECKPOINTS / "wm_l4", "world-model")
    assert set(art.weights) == {"model"} and art.config["model"]["control_dt"] == 0.1
    assert art.metadata["git_commit"] and art.metadata["command"].startswith("swingrl train-wm")
    assert art.normalisation is not None
