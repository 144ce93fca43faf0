"""A bundle is what was exported and nothing else: no file of it leaves the directory, the rig logs the SHA-256 of
every file, a signed bundle runs under a trusted key only as it was signed, and its supervisor cannot widen the
actuation limits the gate was built for."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import socket
import stat

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from swingrl.agents.descent import DescentEnvelope
from swingrl.cli import main as cli
from swingrl.rig.bundle import BundleError, load_bundle
from swingrl.rig.log import TickLog, read_log
from swingrl.rig.signing import fingerprint, load_public_key

METHOD = "swingrl"  # both networks: a world model and an actor with its residual bound


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    """Two key pairs, made through the command line: the lab's and a stranger's."""
    root = tmp_path_factory.mktemp("keys")
    for name in ("lab", "stranger"):
        assert cli(["rig", "keygen", "--out", str(root / name)]) == 0
    return root


@pytest.fixture(scope="module")
def signed(tmp_path_factory, keys):
    """One bundle, exported and signed through the command line."""
    out = tmp_path_factory.mktemp("bundle") / METHOD
    key = keys / "lab" / "bundle_signing.key"
    assert cli(["export", "--method", METHOD, "--out", str(out), "--sign", str(key)]) == 0
    return out


@pytest.fixture
def copy(signed, tmp_path):
    target = tmp_path / "bundle"
    shutil.copytree(signed, target)
    return target


def _pub(keys, who: str = "lab"):
    return keys / who / "bundle_signing.pub"


def _one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert message and "\n" not in message, message
    return message


def _refused(directory, trust=None) -> str:
    with pytest.raises(BundleError) as err:
        load_bundle(directory, trust=trust)
    return _one_line(err)


def _edit_controller(directory, edit) -> None:
    controller = json.loads((directory / "controller.json").read_text())
    edit(controller)
    (directory / "controller.json").write_text(json.dumps(controller, indent=2) + "\n")


def _sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---------------------------------------------------------------------------------------------- digests and links
def test_the_digests_are_the_sha256_of_every_file_of_the_bundle(signed):
    bundle = load_bundle(signed)
    files = {p.name: _sha256(p) for p in signed.iterdir()}
    assert set(files) == {"controller.json", "actor.onnx", "world_model.onnx", "signature.json"}
    assert bundle.digests == files and bundle.signed_by is None  # no key given: the signature is not checked
    assert bundle.digest_summary().startswith(f"controller.json {files['controller.json']}, actor.onnx ")


def test_a_network_that_is_a_symlink_out_of_the_bundle_is_refused(copy, tmp_path):
    outside = tmp_path / "elsewhere.onnx"
    shutil.move(copy / "actor.onnx", outside)
    (copy / "actor.onnx").symlink_to(outside)  # the same bytes: the manifest alone would accept it
    message = _refused(copy)
    assert "actor.onnx is a symlink" in message and "elsewhere.onnx" in message


def test_a_symlinked_controller_json_is_refused(copy, tmp_path):
    outside = tmp_path / "controller.json"
    shutil.move(copy / "controller.json", outside)
    (copy / "controller.json").symlink_to(outside)
    assert "controller.json is a symlink" in _refused(copy)


def test_any_symlink_or_special_file_in_the_bundle_is_refused_but_the_directory_may_be_a_link(copy, tmp_path):
    (tmp_path / "link").symlink_to(copy, target_is_directory=True)
    assert load_bundle(tmp_path / "link").method == METHOD  # bundles/current -> bundles/v3: fine
    (copy / "notes").symlink_to("/etc/hostname")
    assert "notes is a symlink" in _refused(copy)
    (copy / "notes").unlink()
    os.mkfifo(copy / "pipe")  # would block a reader forever
    assert "pipe is not a regular file" in _refused(copy)
    (copy / "pipe").unlink()
    (copy / "more").mkdir()
    assert "more is not a regular file" in _refused(copy)


def test_a_manifest_entry_outside_the_bundle_is_refused(copy):
    _edit_controller(copy, lambda c: c["manifest"].update({"../actor.onnx": "0" * 64}))
    assert "manifest entry '../actor.onnx' is not a file of the bundle" in _refused(copy)


# ---------------------------------------------------------------------------------------------- controller.json
def test_a_residual_bound_of_the_same_length_but_other_values_is_refused(copy):
    bound = json.loads((copy / "controller.json").read_text())["residual_bound"]
    _edit_controller(copy, lambda c: c.update(residual_bound=[bound[0], bound[1], 2 * bound[2]]))
    assert "bounds the residual by [0.1, 0.1, 0.03] m/s, but controller.json says [0.1, 0.1, 0.06]" in _refused(copy)


def test_an_envelope_without_a_descent_command_or_a_malformed_one_is_refused(copy):
    """The swingrl actor commands no descent: an envelope beside it would be a setting nothing obeys."""
    _edit_controller(copy, lambda c: c.update(envelope=dataclasses.asdict(DescentEnvelope())))
    assert "an envelope without an actor that outputs a descent command" in _refused(copy)
    _edit_controller(copy, lambda c: c.update(envelope={"clearance": 0.0075, "open_always": True}))
    assert "open_always" in _refused(copy)
    _edit_controller(copy, lambda c: c.pop("envelope"))
    assert "lacks envelope" in _refused(copy)


@pytest.mark.parametrize("setting, axis, value, bound", [
    ("max_speed", 2, 0.2, "max_speed_z 0.15 m/s"), ("max_speed", 0, 0.31, "max_speed_xy 0.3 m/s"),
    ("max_accel", 1, 1.5, "max_accel_xy 1.0 m/s²"), ("max_accel", 2, 0.6, "max_accel_z 0.5 m/s²")])
def test_a_supervisor_limit_above_the_bundles_actuation_limit_is_refused(copy, setting, axis, value, bound):
    def edit(c):
        c["supervisor"][setting][axis] = value

    _edit_controller(copy, edit)
    message = _refused(copy)
    assert f"supervisor {setting} {'xyz'[axis]} is {value} " in message
    assert f"above the bundle's actuation limit {bound} the gate was built for" in message


def test_a_tighter_supervisor_loads(copy):
    _edit_controller(copy, lambda c: c["supervisor"].update(max_speed=[0.1, 0.1, 0.05], max_accel=[0.5, 0.5, 0.2]))
    assert load_bundle(copy).supervisor.max_speed == (0.1, 0.1, 0.05)


# ---------------------------------------------------------------------------------------------- signatures
def test_a_signed_bundle_loads_with_its_key_only(signed, keys):
    bundle = load_bundle(signed, trust=_pub(keys))
    assert bundle.signed_by == fingerprint(load_public_key(_pub(keys)))
    assert bundle.digest_summary().endswith(f"signed by the trusted key {bundle.signed_by}")
    stranger = fingerprint(load_public_key(_pub(keys, "stranger")))
    assert f"is signed by the key {bundle.signed_by}, not by the trusted key {stranger}" in _refused(
        signed, _pub(keys, "stranger"))


def test_an_edited_supervisor_limit_is_refused_under_trust_until_signed_again(copy, keys):
    _edit_controller(copy, lambda c: c["supervisor"].update(max_speed=[0.2, 0.2, 0.1]))
    assert load_bundle(copy).supervisor.max_speed == (0.2, 0.2, 0.1)  # without a key: a valid edit
    message = _refused(copy, _pub(keys))
    assert "is not the bundle that was signed (controller.json changed)" in message and "sign it again" in message
    assert cli(["rig", "sign", "--bundle", str(copy), "--key", str(keys / "lab" / "bundle_signing.key")]) == 0
    assert load_bundle(copy, trust=_pub(keys)).supervisor.max_speed == (0.2, 0.2, 0.1)


def test_a_swapped_network_with_its_manifest_hash_updated_is_refused_under_trust(copy, keys):
    model = onnx.load(str(copy / "actor.onnx"))
    weights = max(model.graph.initializer, key=lambda t: int(np.prod(t.dims)))
    weights.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(weights) * 1.5, weights.name))
    onnx.save(model, str(copy / "actor.onnx"))  # another actor, the same metadata
    _edit_controller(copy, lambda c: c["manifest"].update({"actor.onnx": _sha256(copy / "actor.onnx")}))
    assert load_bundle(copy).method == METHOD  # the manifest alone cannot tell
    assert "(actor.onnx changed, controller.json changed)" in _refused(copy, _pub(keys))


def test_an_added_removed_or_unsigned_file_and_a_forged_list_are_refused_under_trust(copy, keys):
    (copy / "notes.txt").write_text("mine")
    assert "(notes.txt added)" in _refused(copy, _pub(keys))
    (copy / "notes.txt").unlink()
    signature = json.loads((copy / "signature.json").read_text())
    forged = dict(signature, files={**signature["files"], "notes.txt": "0" * 64})
    (copy / "signature.json").write_text(json.dumps(forged))
    assert "(notes.txt removed)" in _refused(copy, _pub(keys))
    _edit_controller(copy, lambda c: c["supervisor"].update(hold_after=2.0))  # the list edited to match
    forged = dict(signature, files={**signature["files"], "controller.json": _sha256(copy / "controller.json")})
    (copy / "signature.json").write_text(json.dumps(forged))
    assert "holds no valid signature by the trusted key" in _refused(copy, _pub(keys))
    (copy / "signature.json").unlink()
    assert "is not signed (no signature.json) but a trusted key was given" in _refused(copy, _pub(keys))
    assert load_bundle(copy).supervisor.hold_after == 2.0  # without a key, a signature is not required


def test_export_replaces_a_signed_bundle_and_refuses_a_bad_key_before_any_work(copy, keys, tmp_path, capsys):
    assert cli(["export", "--method", "prior-wm", "--out", str(copy)]) == 0  # over a signed one: unsigned now
    assert not (copy / "signature.json").exists() and not (copy / "actor.onnx").exists()
    assert "is not signed" in _refused(copy, _pub(keys))
    capsys.readouterr()
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    for key, message in [(bad, "is not a PEM private key"), (_pub(keys), "that is a public key"),
                         (tmp_path / "absent.key", "does not exist")]:
        assert cli(["export", "--method", METHOD, "--out", str(tmp_path / "new"), "--sign", str(key)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("swingrl export: error: signing key") and message in err[0]
        assert not (tmp_path / "new").exists()


def test_keygen_writes_a_private_key_only_its_owner_reads_and_never_overwrites(tmp_path, capsys):
    assert cli(["rig", "keygen", "--out", str(tmp_path / "k")]) == 0
    private, public = tmp_path / "k" / "bundle_signing.key", tmp_path / "k" / "bundle_signing.pub"
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert fingerprint(load_public_key(public)) in capsys.readouterr().out
    assert cli(["rig", "keygen", "--out", str(tmp_path / "k")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds bundle_signing.key, bundle_signing.pub" in err[0]


def test_rig_serve_refuses_an_untrusted_bundle_or_a_bad_key_in_one_line(signed, keys, tmp_path, capsys):
    bad = tmp_path / "bad.pub"
    bad.write_text("-----BEGIN PUBLIC KEY-----\nAAAA\n-----END PUBLIC KEY-----\n")
    for trust, message in [(_pub(keys, "stranger"), "not by the trusted key"), (bad, "is not a PEM public key"),
                           (keys / "lab" / "bundle_signing.key", "that is a private key")]:
        assert cli(["rig", "serve", "--bundle", str(signed), "--trust", str(trust)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("swingrl rig serve: error: ") and message in err[0]


# ---------------------------------------------------------------------------------------------- the log
def test_rig_serve_prints_and_logs_the_sha256_of_every_file(signed, keys, tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    handlers = {num: signal.getsignal(num) for num in (signal.SIGTERM, signal.SIGINT)}
    try:
        assert cli(["rig", "serve", "--bundle", str(signed), "--trust", str(_pub(keys)), "--ticks", "2",
                    "--listen", f"tcp/127.0.0.1:{port}", "--log", str(tmp_path / "run.mcap")]) == 0
    finally:
        for num, handler in handlers.items():
            signal.signal(num, handler)
    digests = {p.name: _sha256(p) for p in signed.iterdir()}
    first = capsys.readouterr().err.splitlines()[0]
    assert first.startswith(f"swingrl rig serve: bundle {signed} SHA-256 controller.json {digests['controller.json']}")
    assert all(f"{name} {digest}" in first for name, digest in digests.items()) and "signed by the trusted key" in first
    run = read_log(tmp_path / "run.mcap")
    assert run.bundle_sha256 == digests and run.agent == {"bundle": str(signed.resolve())} and run.ticks


def test_a_log_without_a_bundle_reads_with_no_digests(tmp_path):
    from swingrl.agents.methods import make_agent
    from swingrl.rig.runtime import RigController

    with TickLog(tmp_path / "plain.mcap", agent={"method": "prior", "level": "L5"}) as log:
        RigController(lambda: make_agent("prior", "L5"), log=log).start(0.0)
    run = read_log(tmp_path / "plain.mcap")
    assert run.bundle_sha256 == {} and run.agent == {"method": "prior", "level": "L5"}
