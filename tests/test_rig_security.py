"""The secured bus: `swingrl rig secure`'s lab CA, certificates and Zenoh configurations, used through
``--zenoh-config``. Between a controller and a rig holding them, messages flow over mutually authenticated TLS;
a peer without a certificate of the lab CA gets no link, and a peer holding the other role's certificate gets a
link on which the access-control list drops everything its role may not send: it can neither feed the server nor
command the rig. An endpoint off loopback without TLS is refused unless insecure; a bad configuration file is one
line. Everything runs on 127.0.0.1, on ports the OS picks.
"""

from __future__ import annotations

import json
import queue
import stat
import time
from pathlib import Path

import numpy as np
import pytest

from swingrl.cli import main as cli
from swingrl.rig import messages
from swingrl.rig.config import RigClock
from swingrl.rig.secure import CAMERA_NAME, CONTROLLER_NAME, RIG_NAME, write_recipe, zenoh_settings
from swingrl.rig.simrig import ServerProcess, free_endpoint
from swingrl.rig.transport import RIG_INPUTS, Link, check_endpoint, load_config, session_config

ROGUE_SENDS = ("proprio", "camera", "context", "estop", "trial", "command")


@pytest.fixture(scope="module")
def lab(tmp_path_factory) -> Path:
    """The recipe's folder: the lab CA, both certificates and keys, controller.json5 and rig.json5."""
    return write_recipe(tmp_path_factory.mktemp("lab"))["ca.pem"].parent


@pytest.fixture(scope="module")
def other_lab(tmp_path_factory) -> Path:
    """The same recipe run again: another CA, certificates with the same common names."""
    return write_recipe(tmp_path_factory.mktemp("other_lab"))["ca.pem"].parent


def tls_only(folder: Path, role: str, path: Path, certificate: bool = True) -> Path:
    """A rogue's configuration: a role's TLS settings (optionally without its certificate) and no access control
    of its own, so that whatever it may send, it sends."""
    tls = zenoh_settings(folder, role)["transport"]["link"]["tls"]
    if not certificate:
        for name in ("listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key"):
            tls.pop(name)
    path.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
    return path


class Inbox:
    """Every payload a link received, by kind."""

    def __init__(self):
        self.queue, self.got = queue.SimpleQueue(), []

    def __call__(self, kind: str, payload: bytes, arrival: float) -> None:
        self.queue.put((kind, payload))

    def until(self, predicate, timeout: float = 10.0) -> list[tuple[str, bytes]]:
        """Collect until ``predicate(kind, payload)`` holds for one received payload (TimeoutError otherwise)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                item = self.queue.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                raise TimeoutError(f"not received within {timeout:g} s; got {[k for k, _ in self.got]}") from None
            self.got.append(item)
            if predicate(*item):
                return self.got

    def drain(self, settle: float = 0.3) -> list[tuple[str, bytes]]:
        time.sleep(settle)
        while not self.queue.empty():
            self.got.append(self.queue.get())
        return self.got


def rogue_messages(now: float) -> list[tuple[str, bytes]]:
    """What a hostile peer tries: release the e-stop, stop or restart the trial, inject a camera packet, a
    context, a proprio and a command, and a payload that does not decode. Its marker: x = 9.0 m."""
    return [(messages.KIND[type(m)], messages.encode(m)) for m in (
        messages.EStop(now, False), messages.Trial(now, "stop"), messages.Trial(now + 0.3, "start"),
        messages.CameraPacket(now, (0.0, 0.0), (0.0, 0.0), 0.3, 0.0, (9.0, 0.0), 0.0, 0.0),
        messages.Context(now, 9.0, 1.0, (0.0, 0.0)), messages.Proprio(now, (9.0, 0.0, 1.0), (0.0, 0.0, 0.0)),
        messages.Command(now, 1, (0.3, 0.0, 0.0), "run", now + 0.3),
    )] + [("camera", b"\xff not a message")]


def rogue_link(endpoint: str, **kwargs) -> Link | None:
    """A peer that sends every kind on ``endpoint``, or None where Zenoh refuses to open it at all."""
    try:
        return Link(connect=[endpoint], sends=ROGUE_SENDS, **kwargs)
    except ValueError:
        return None


def attack(rogue: Link | None, witness: Link, witness_message, inbox: Inbox, rounds: int = 8) -> list:
    """The rogue's messages interleaved with the legitimate peer's ``witness_message``; everything the receiving
    side got since the last attack on it, once the last witness message has come (so anything the rogue sent
    before it, in this attack or an earlier one, had its chance)."""
    first = len(inbox.got)
    witness_item = (messages.KIND[type(witness_message)], messages.encode(witness_message))
    for _ in range(rounds):
        if rogue is not None:
            for kind, payload in rogue_messages(time.monotonic()):
                rogue.send_payload(kind, payload)
        witness.send(witness_message)
        time.sleep(0.02)
    inbox.until(lambda *item: inbox.got[first:].count(witness_item) >= rounds)
    return inbox.drain()[first:]


def from_rogue(got: list[tuple[str, bytes]], witness_message) -> list[str]:
    witness = messages.encode(witness_message)
    return [kind for kind, payload in got if payload != witness]


@pytest.fixture
def controller_and_rig(lab):
    """The controller's link listening on TLS with controller.json5, a rig's link connected with rig.json5 and
    matched; (endpoint, controller link, what it received, rig link, what the rig received)."""
    endpoint, at_server, at_rig = free_endpoint("tls"), Inbox(), Inbox()
    with Link(listen=[endpoint], receives=RIG_INPUTS, sends=("command",), on_payload=at_server,
              zenoh_config=lab / "controller.json5") as server, \
            Link(connect=[endpoint], sends=RIG_INPUTS, receives=("command",), on_payload=at_rig,
                 zenoh_config=lab / "rig.json5") as rig:
        rig.wait_for_receiver("proprio", timeout=10)
        server.wait_for_receiver("command", timeout=10)
        yield endpoint, server, at_server, rig, at_rig


WITNESS = messages.Proprio(1.0, (0.1, 0.0, 1.0), (0.0, 0.0, 0.0))
COMMAND = messages.Command(1.0, 1, (0.0, 0.0, 0.0), "wait", 1.3)


# ---------------------------------------------------------------------------------------------- the recipe
def test_the_recipe_writes_a_ca_two_roles_and_private_keys_0600(lab, capsys):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    for role, common_name in (("controller", CONTROLLER_NAME), ("rig", RIG_NAME), ("camera", CAMERA_NAME)):
        assert stat.S_IMODE((lab / f"{role}.key").stat().st_mode) == 0o600
        cert = x509.load_pem_x509_certificate((lab / f"{role}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == common_name
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "127.0.0.1" in {str(ip) for ip in names.get_values_for_type(x509.IPAddress)}
        load_config(lab / f"{role}.json5")  # Zenoh reads it
        acl = zenoh_settings(lab, role)["access_control"]
        assert acl["enabled"] and acl["default_permission"] == "deny"
    assert not (lab / "ca.key").exists()  # nothing more is signed with the lab CA
    assert cli(["rig", "secure", "--out", str(lab)]) == 2  # a lab's keys are not replaced by mistake
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds" in err[0] and "--overwrite" in err[0]


def test_rig_secure_prints_the_three_commands(tmp_path, capsys):
    assert cli(["rig", "secure", "--out", str(tmp_path / "tls"), "--rig", "bench", "--endpoint",
                "tls/192.168.7.2:7447"]) == 0
    out = capsys.readouterr().out
    assert "swingrl rig serve" in out and "--listen tls/192.168.7.2:7447" in out and "controller.json5" in out
    assert "swingrl rig sim" in out and "--connect tls/192.168.7.2:7447" in out and "rig.json5" in out
    assert "swingrl rig perceive" in out and "camera.json5" in out and "camera.key" in out
    assert "swingrl/bench/command" in (tmp_path / "tls" / "rig.json5").read_text()
    assert cli(["rig", "secure", "--out", str(tmp_path / "plain"), "--endpoint", "tcp/127.0.0.1:7447"]) == 2
    assert "tls/" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- on the wire
def test_the_controller_and_the_rig_talk_over_mtls(controller_and_rig):
    _, server, at_server, rig, at_rig = controller_and_rig
    rig.send(WITNESS)
    assert at_server.until(lambda kind, payload: kind == "proprio")[-1][1] == messages.encode(WITNESS)
    server.send(COMMAND)
    assert at_rig.until(lambda kind, payload: kind == "command")[-1][1] == messages.encode(COMMAND)


@pytest.mark.parametrize("peer", ["plain tcp", "tls without a certificate", "a certificate of another CA"])
def test_a_peer_without_the_labs_certificate_gets_nothing_through(controller_and_rig, lab, other_lab, tmp_path,
                                                                   peer):
    endpoint, server, at_server, rig, at_rig = controller_and_rig
    if peer == "plain tcp":
        rogue = rogue_link(endpoint.replace("tls/", "tcp/"))
    elif peer == "tls without a certificate":  # it trusts the lab CA, but has nothing to show for itself
        rogue = rogue_link(endpoint, zenoh_config=tls_only(lab, "rig", tmp_path / "c.json5", certificate=False))
    else:
        rogue = rogue_link(endpoint, zenoh_config=other_lab / "rig.json5")
    try:
        assert from_rogue(attack(rogue, rig, WITNESS, at_server), WITNESS) == []  # the server heard only the rig
        assert from_rogue(attack(None, server, COMMAND, at_rig), COMMAND) == []  # the rig only the controller
    finally:
        if rogue is not None:
            rogue.close()


def test_the_other_roles_certificate_neither_feeds_the_server_nor_commands_the_rig(controller_and_rig, lab,
                                                                                    tmp_path):
    endpoint, server, at_server, rig, at_rig = controller_and_rig
    # the controller's certificate on the server's port: no rig input it sends arrives
    with Link(connect=[endpoint], sends=ROGUE_SENDS, zenoh_config=tls_only(lab, "controller", tmp_path / "c.json5")) \
            as rogue:
        assert from_rogue(attack(rogue, rig, WITNESS, at_server), WITNESS) == []
        assert from_rogue(attack(rogue, server, COMMAND, at_rig), COMMAND) == []  # nor does a command via it
    # the rig's certificate is the rig's: its inputs do reach the server (the same path, allowed), its command not
    with Link(connect=[endpoint], sends=ROGUE_SENDS, zenoh_config=tls_only(lab, "rig", tmp_path / "r.json5")) \
            as rig_role:
        got = from_rogue(attack(rig_role, rig, WITNESS, at_server), WITNESS)
        assert {"estop", "trial", "camera", "context", "proprio"} <= set(got) and "command" not in got
        assert from_rogue(attack(rig_role, server, COMMAND, at_rig), COMMAND) == []


def test_a_rig_that_listens_takes_commands_from_the_controllers_certificate_only(lab, tmp_path):
    endpoint, at_rig = free_endpoint("tls"), Inbox()
    with Link(listen=[endpoint], sends=("proprio",), receives=("command",), on_payload=at_rig,
              zenoh_config=lab / "rig.json5"), \
            Link(connect=[endpoint], sends=("command",), receives=RIG_INPUTS,
                 zenoh_config=lab / "controller.json5") as controller:
        controller.wait_for_receiver("command", timeout=10)
        with Link(connect=[endpoint], sends=ROGUE_SENDS, zenoh_config=tls_only(lab, "rig", tmp_path / "r.json5")) \
                as rogue:
            assert from_rogue(attack(rogue, controller, COMMAND, at_rig), COMMAND) == []


# ---------------------------------------------------------------------------------------------- refusals
def test_an_endpoint_off_loopback_without_tls_is_refused_unless_insecure(capsys):
    for endpoint in ("tcp/0.0.0.0:7447", "tcp/192.168.1.20:7447", "udp/10.0.0.1:7447", "tcp/[::]:7447",
                     "tcp/robot.lab:7447", "ws/0.0.0.0:7447"):
        with pytest.raises(ValueError, match="--insecure") as err:
            session_config(listen=[endpoint])
        assert "\n" not in str(err.value) and endpoint in str(err.value)
        session_config(listen=[endpoint], insecure=True)
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/127.3.2.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447",
                     "tls/0.0.0.0:7447", "quic/192.168.1.20:7447", "unixsock-stream//tmp/swingrl.sock"):
        check_endpoint(endpoint)
    with pytest.raises(ValueError, match="--insecure"):
        session_config(connect=["tcp/127.0.0.1:7447", "tcp/10.1.1.1:7447"])
    for command in (["rig", "serve", "--listen", "tcp/0.0.0.0:7447"],
                    ["rig", "sim", "--connect", "tcp/192.168.1.20:7447"]):
        assert cli(command) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--insecure" in err[0] and err[0].startswith(f"swingrl {command[0]} {command[1]}")


def test_a_configuration_file_keeps_its_settings_under_the_given_endpoints(lab, tmp_path):
    path = tmp_path / "user.json5"
    path.write_text('{ mode: "client", listen: { endpoints: ["tcp/10.9.9.9:1"] }, '
                    + json.dumps(zenoh_settings(lab, "controller"))[1:-1] + "}")
    config = session_config(listen=["tls/127.0.0.1:7447"], zenoh_config=path)
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("access_control/enabled")) is True
    assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True


def test_a_bad_or_missing_configuration_file_is_one_line(tmp_path, capsys):
    broken, unknown = tmp_path / "broken.json5", tmp_path / "unknown.json5"
    broken.write_text("{ mode: ")
    unknown.write_text("{ bogus_setting: 1 }")
    for path, says in ((tmp_path / "missing.json5", "no such file"), (broken, "expected"), (unknown, "bogus")):
        with pytest.raises(ValueError, match=says) as err:
            session_config(listen=["tcp/127.0.0.1:7447"], zenoh_config=path)
        assert "\n" not in str(err.value) and str(path) in str(err.value)
        for command in (["rig", "serve"], ["rig", "sim"], ["rig", "trials", "--out", str(tmp_path / "t")]):
            assert cli([*command, "--zenoh-config" if command[1] != "trials" else "--zenoh-config-rig",
                        str(path)]) == 2
            err_lines = capsys.readouterr().err.strip().splitlines()
            assert len(err_lines) == 1 and str(path) in err_lines[0], err_lines
    assert not (tmp_path / "t").exists()


# ---------------------------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    from swingrl.rig.bundle import export

    return export("swingrl", tmp_path_factory.mktemp("bundle") / "swingrl")


@pytest.mark.timeout(240)
def test_a_secured_server_ignores_rogues_and_obeys_its_rig(bundle, lab, other_lab, tmp_path):
    """`swingrl rig serve` on TLS with controller.json5: the rig engages the e-stop; rogues without the lab's
    certificate, with another CA's, and with the controller's own certificate release it, stop and restart the
    trial and inject packets and garbage; the server goes on, its commands stay in mode estop, it counted no
    malformed payload, and it stops when the rig tells it to."""
    endpoint, epoch, at_rig = free_endpoint("tls"), time.monotonic(), Inbox()
    clock = RigClock(epoch, 1.0)
    server = ServerProcess(bundle, endpoint, epoch, 1.0, zenoh_config=lab / "controller.json5")
    rogues = []
    try:
        with Link(connect=[endpoint], sends=RIG_INPUTS, receives=("command",), on_payload=at_rig, clock=clock.now,
                  zenoh_config=lab / "rig.json5") as rig:
            rig.wait_for_receiver("estop", timeout=120)
            rig.send(messages.EStop(clock.now(), True))

            def in_mode(mode):
                return lambda kind, payload: kind == "command" and messages.decode(payload).mode == mode

            at_rig.until(in_mode("estop"), timeout=20)
            rogues = [r for r in (
                rogue_link(endpoint.replace("tls/", "tcp/")),
                rogue_link(endpoint, zenoh_config=other_lab / "rig.json5"),
                rogue_link(endpoint, zenoh_config=tls_only(lab, "controller", tmp_path / "c.json5")),
            ) if r is not None]
            time.sleep(0.5)  # every rogue has had its chance to connect
            for _ in range(10):
                for rogue in rogues:
                    for kind, payload in rogue_messages(clock.now()):
                        rogue.send_payload(kind, payload)
                time.sleep(0.05)
            time.sleep(0.5)  # several ticks after the last rogue message
            assert server.process.poll() is None, server.errors()  # no rogue stop reached it
            at_rig.drain(0.0)
            after = len(at_rig.got)
            at_rig.until(lambda kind, payload: kind == "command" and len(at_rig.got) >= after + 5, timeout=20)
            modes = {messages.decode(p).mode for k, p in at_rig.got[after:] if k == "command"}
            assert modes == {"estop"}, modes  # no rogue release reached it
            rig.send_until_unsubscribed(messages.Trial(clock.now(), "stop"), timeout=30)
        summary = server.finish(timeout=60)
    finally:
        for rogue in rogues:
            rogue.close()
        server.kill()
    assert summary["stopped"] == "stop message" and summary["malformed"] == 0  # no rogue garbage reached it


@pytest.mark.timeout(120)
def test_the_camera_role_reads_the_rig_s_images_and_may_only_give_the_controller_camera_packets(lab, tmp_path):
    """Three processes' links on mTLS: the rig's (rig.json5) sends images and proprio, the perception process's
    (camera.json5) receives them and sends camera packets to the controller (controller.json5), which takes them.
    A peer with the camera's certificate and no access control of its own cannot release the e-stop or end the
    trial: the controller's list gives that certificate camera packets and heartbeats only."""
    from swingrl.rig.images import encode_image

    controller_end, rig_end = free_endpoint("tls"), free_endpoint("tls")
    at_controller, at_camera = Inbox(), Inbox()
    packet = messages.CameraPacket(1.0, (0.01, 0.0), (0.0, 0.0), 0.3, 0.0, (0.0, 0.0), 0.0, 0.0)
    with Link(listen=[controller_end], receives=RIG_INPUTS, sends=("command",), on_payload=at_controller,
              zenoh_config=lab / "controller.json5"), \
            Link(connect=[controller_end], listen=[rig_end], sends=("image", "proprio"), receives=("command",),
                 zenoh_config=lab / "rig.json5") as rig, \
            Link(connect=[controller_end, rig_end], sends=("camera", "camera_alive"), receives=("image", "proprio"),
                 on_payload=at_camera, zenoh_config=lab / "camera.json5") as camera:
        rig.wait_for_receiver("image", timeout=20)
        camera.wait_for_receiver("camera", timeout=20)
        rig.send_payload("image", encode_image(0, 1.0, np.zeros((8, 8), np.uint8)))
        for _ in range(50):  # the controller's match of proprio may come before the camera's: send until it has one
            rig.send(WITNESS)
            try:
                at_camera.until(lambda kind, payload: kind == "proprio", timeout=0.2)
                break
            except TimeoutError:
                continue
        at_camera.drain()
        assert {kind for kind, _ in at_camera.got} == {"image", "proprio"}
        assert "proprio" in {kind for kind, _ in at_controller.drain()}  # the rig's own, before the attack
        rogue = rogue_link(controller_end, zenoh_config=tls_only(lab, "camera", tmp_path / "camera_rogue.json5"))
        assert rogue is not None
        try:
            time.sleep(0.5)
            got = attack(rogue, camera, packet, at_controller)
        finally:
            rogue.close()
    kinds = [kind for kind, payload in got if payload != messages.encode(packet)]
    assert set(kinds) <= {"camera"}, kinds  # the rogue's camera packets pass (its role's); nothing else does
