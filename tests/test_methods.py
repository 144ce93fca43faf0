"""Methods as data (swingrl.agents.methods): one registry of MethodSpecs, read everywhere, compared nowhere else."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from swingrl.agents import methods
from swingrl.agents.methods import CONTROLLERS, METHODS, MethodSpec, make_agent, register, register_controller

ROOT = Path(__file__).resolve().parents[1]
REGISTRY = ROOT / "swingrl" / "agents" / "methods.py"


SPEC_FIELDS = {f.name for f in dataclasses.fields(MethodSpec)} - {"name"}


def _compared_names(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, method name) of every comparison (==, !=, in, not in, is) whose operand is a method name or a
    literal tuple, list or set holding one; a comparison with a spec's field (``spec.controller == "mpc"``: the
    MPC controller, not the method) is what the registry is for."""
    names = set(METHODS)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Compare) or any(
                isinstance(o, ast.Attribute) and o.attr in SPEC_FIELDS for o in (node.left, *node.comparators)):
            continue
        for operand in (node.left, *node.comparators):
            values = operand.elts if isinstance(operand, (ast.Tuple, ast.List, ast.Set)) else [operand]
            found += [(node.lineno, v.value) for v in values
                      if isinstance(v, ast.Constant) and isinstance(v.value, str) and v.value in names]
    return found


def test_no_module_outside_the_registry_compares_a_method_name():
    offenders = []
    for folder in ("swingrl", "benchmarks", "scripts"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path == REGISTRY:
                continue
            offenders += [f"{path.relative_to(ROOT)}:{line}: {name!r}"
                          for line, name in _compared_names(ast.parse(path.read_text()))]
    assert not offenders, "compare a MethodSpec field instead of the name:\n" + "\n".join(offenders)


def test_the_scan_finds_a_comparison_written_the_usual_ways():
    code = ('if method == "swingrl": pass\nif m in ("pid", "mpc"): pass\nx = "prior-wm" != y\nz = "swingrl"\n'
            'ok = spec.controller == "mpc"\n')
    assert [name for _, name in _compared_names(ast.parse(code))] == ["swingrl", "pid", "mpc", "prior-wm"]


def test_every_spec_is_consistent_and_every_learned_method_has_its_artifact():
    assert len(METHODS) == 10
    for spec in METHODS.values():
        assert spec.controller in CONTROLLERS
        assert spec.needs_checkpoint == (spec.estimator == "world-model" or spec.residual != "none")
        if spec.needs_checkpoint:
            assert spec.default_checkpoint.is_dir() and spec.train_command
        if spec.trained_by is not None:
            trainer = METHODS[spec.trained_by]
            assert trainer.trainable and trainer.artifact_kind == "policy"
        for other in (spec.continues, spec.starts_from):
            assert other is None or METHODS[other].trainable
    assert {m for m, s in METHODS.items() if s.trainable} == {"swingrl", "residual-rl", "swingrl-descent"}


@pytest.mark.parametrize("bad", [
    {"estimator": "world-model"},  # a learned part without its artifact
    {"artifact": "swingrl", "artifact_kind": "policy"},  # an artifact, nothing learned from it
    {"residual": "velocity", "artifact": "wm_l4", "artifact_kind": "world-model"},  # a residual needs a policy
    {"height": "kinematic"},  # the kinematic height refines a world model's estimate
])
def test_an_inconsistent_spec_is_refused(bad):
    with pytest.raises(ValueError, match="method 'x'"):
        MethodSpec("x", "a test", **bad)


def test_reported_as_reads_the_training_method_and_its_schedule():
    assert methods.reported_as({"method": "swingrl", "curriculum": True}) == (
        "swingrl", "swingrl-no-wm", "swingrl-no-residual")
    assert methods.reported_as({"method": "swingrl", "curriculum": False}) == ("swingrl-no-curriculum",)
    assert methods.reported_as({"method": "residual-rl", "curriculum": True}) == ("residual-rl",)
    assert methods.reported_as({"method": "swingrl-descent", "curriculum": True}) == ("swingrl-descent",)
    assert methods.reported_as({"method": "a-method-nobody-registered"}) == ()


def test_a_new_method_is_one_registry_entry(monkeypatch):
    """A user's own controller over the shipped world model, as docs/new_method.md writes it."""
    from swingrl.agents.prior import AntiSwingPrior, PriorConfig

    monkeypatch.setattr(methods, "METHODS", dict(METHODS))
    monkeypatch.setattr(methods, "CONTROLLERS", dict(CONTROLLERS))

    class Slower(AntiSwingPrior):  # the prior with its descent at half speed
        def target(self, state, obs):
            u = super().target(state, obs)
            return np.array([u[0], u[1], 0.5 * u[2]])

    register_controller("slow-prior", lambda env: Slower(PriorConfig(), env=env))
    register(MethodSpec("slow-prior-wm", "the shipped world model + a slower prior", controller="slow-prior",
                        estimator="world-model", artifact="wm_l4", artifact_kind="world-model",
                        train_command="RETRAIN_WM=1 scripts/reproduce.sh"))
    agent = make_agent("slow-prior-wm", "L3")
    assert isinstance(agent.controller, Slower) and type(agent.estimator).__name__ == "WorldModelEstimator"
    with pytest.raises(ValueError, match="already registered"):
        register(dataclasses.replace(methods.METHODS["prior"]))
    with pytest.raises(ValueError, match="unknown controller"):
        register(MethodSpec("y", "a test", controller="none-such"))


def test_a_wrong_level_or_method_name_is_one_clear_error():
    with pytest.raises(ValueError, match="valid methods are pid, mpc"):
        make_agent("swingrl2")
    with pytest.raises(ValueError, match="L9"):
        make_agent("pid", "L9")
