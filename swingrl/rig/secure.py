"""`swingrl rig secure`: a lab CA, a certificate for the rig, one for the controller and one for the cameras'
perception process, and the three Zenoh configurations that make the bus mutually authenticated (TLS with client
certificates) and access-controlled.

Without them, anyone who reaches the controller's port is obeyed: a process that knows the key names can release
an e-stop, end a trial or inject camera packets. With them (``--zenoh-config``, :mod:`swingrl.rig.transport`):

* a link is TLS, both sides present a certificate signed by the lab CA (``enable_mtls``), and the connecting side
  checks the listener's certificate names the host it dialled (``verify_name_on_connect``; the endpoint's host and
  the loopback names are in every certificate's subject alternative names);
* each side's ``access_control`` denies by default and allows, per peer certificate common name, only its role:
  the rig's certificate (``swingrl-rig``) may put ``proprio``, ``camera``, ``camera_alive``, ``context``, ``estop``
  and ``trial`` of its rig and subscribe to its ``command``; the controller's (``swingrl-controller``) may put ``command`` and
  subscribe to the rig inputs; the camera's (``swingrl-camera``, ``swingrl rig perceive``) may read the rig's
  ``image`` and ``proprio`` and put ``camera`` and ``camera_alive`` to the controller, nothing else (``FLOWS``). A
  peer without a certificate of this CA never gets a link; one with another role's certificate gets a link whose
  every message outside that role's flows is dropped.

The CA's private key is not kept (nothing else is to be signed with it; run the recipe again to renew). Private
keys are written with mode 0600. This is a recipe for a lab bench: a lab with its own PKI issues its own
certificates and points the same configurations at them.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path

from swingrl.rig.transport import CAMERA_IMAGES, CONTROLLER_OUTPUTS, DEFAULT_RIG, RIG_INPUTS, endpoint_host, key

RIG_NAME = "swingrl-rig"  # common name of the rig's certificate: the ACL's subject for the rig inputs
CONTROLLER_NAME = "swingrl-controller"  # common name of the controller's certificate: the subject for commands
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"
CAMERA_NAME = "swingrl-camera"  # common name of the perception process's certificate (swingrl rig perceive)
ROLES = {"controller": CONTROLLER_NAME, "rig": RIG_NAME, "camera": CAMERA_NAME}
# Who may put what to whom: (sender, receiver, kinds). The rig may still send camera packets itself (a lab whose
# cameras publish poses), or leave them to the camera role's process, which reads the rig's images and proprio.
FLOWS = (("rig", "controller", RIG_INPUTS), ("controller", "rig", CONTROLLER_OUTPUTS),
         ("camera", "controller", ("camera", "camera_alive")), ("rig", "camera", CAMERA_IMAGES + ("proprio",)))
FILES = ("ca.pem", *(f"{role}.{ext}" for role in ROLES for ext in ("pem", "key", "json5")))


@dataclass(frozen=True)
class SecureConfig:
    out: Path = Path("rig_tls")
    """Folder for ca.pem, controller.pem/.key, rig.pem/.key, camera.pem/.key and their .json5 configurations."""
    rig: str = DEFAULT_RIG
    """Rig name: the access-control rules cover swingrl/<rig>/… only."""
    endpoint: str = DEFAULT_TLS_ENDPOINT
    """The tls/ endpoint the controller listens on and the rig dials: its host goes into every certificate."""
    days: float = 365.0
    """Validity of the CA and of every certificate, in days."""
    overwrite: bool = False
    """Replace certificates and keys already in OUT (otherwise refused, so a lab's keys are not lost by mistake)."""


def write_recipe(out: Path, rig: str = DEFAULT_RIG, endpoint: str = DEFAULT_TLS_ENDPOINT, days: float = 365.0,
                 overwrite: bool = False) -> dict[str, Path]:
    """Write the lab CA's certificate, the rig's and the controller's certificate and key, and ``controller.json5``
    and ``rig.json5`` into ``out``; the paths written, by file name."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key(rig, "command")  # a bad rig name is one line, before anything is written
    protocol = endpoint.partition("/")[0]
    if protocol not in ("tls", "quic"):
        raise ValueError(f"--endpoint must be a tls/ or quic/ endpoint (e.g. {DEFAULT_TLS_ENDPOINT}), got {endpoint!r}")
    host = endpoint_host(endpoint)
    if not host:
        raise ValueError(f"--endpoint {endpoint!r} names no host")
    if not 0 < days <= 3650:
        raise ValueError(f"--days must lie in (0, 3650], got {days}")
    out = Path(out)
    taken = [name for name in FILES if (out / name).exists()]
    if taken and not overwrite:
        raise ValueError(f"--out {out} already holds {', '.join(taken)}: give another folder, or --overwrite")
    out.mkdir(parents=True, exist_ok=True)

    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)  # 5 min: clock skew

    def name(common_name: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "SwingRL lab"),
                          x509.NameAttribute(NameOID.COMMON_NAME, common_name)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("swingrl-lab-ca")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                       crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    alt_names: list[x509.GeneralName] = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                                         x509.IPAddress(ipaddress.ip_address("::1"))]
    try:
        extra: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        extra = x509.DNSName(host)
    if extra not in alt_names:
        alt_names.append(extra)

    written: dict[str, Path] = {"ca.pem": _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM))}
    for role, common_name in ROLES.items():
        leaf_key = ec.generate_private_key(ec.SECP256R1())
        leaf = (x509.CertificateBuilder().subject_name(name(common_name)).issuer_name(ca_name)
                .public_key(leaf_key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(alt_names), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        written[f"{role}.pem"] = _write(out / f"{role}.pem", leaf.public_bytes(serialization.Encoding.PEM))
        written[f"{role}.key"] = _write(out / f"{role}.key", leaf_key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()), private=True)
    for role in ROLES:
        text = json.dumps(zenoh_settings(out, role, rig), indent=2)
        written[f"{role}.json5"] = _write(out / f"{role}.json5", (_HEADER[role] + text + "\n").encode())
    return written


_HEADER = {
    "controller": "// swingrl rig serve --zenoh-config: mTLS with the lab CA; only the rig's certificate may put\n"
                  "// the rig inputs, and only to it go the commands. Endpoints come from --listen / --connect.\n",
    "rig": "// the rig side's --zenoh-config: mTLS with the lab CA; only the controller's certificate may put\n"
           "// commands, and only to it go the rig inputs (and to the camera's: images and proprio).\n",
    "camera": "// swingrl rig perceive --zenoh-config: mTLS with the lab CA; images and proprio only from the rig's\n"
              "// certificate, camera packets and heartbeats only to the controller's.\n",
}


def zenoh_settings(folder: Path, role: str, rig: str = DEFAULT_RIG) -> dict:
    """One side's Zenoh configuration (``role`` one of ``ROLES``): TLS with this side's certificate on both listen
    and connect, client certificates required, and the access-control list of its role: per peer role, the
    ``FLOWS`` between the two and nothing else."""
    folder = Path(folder).resolve()
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")

    def rule(rule_id: str, message: str, flow: str, keys: list[str]) -> dict:
        return {"id": rule_id, "messages": [message], "flows": [flow], "permission": "allow", "key_exprs": keys}

    rules, subjects, policies = [], [], []
    for peer, common_name in ROLES.items():
        received = [key(rig, kind) for sender, receiver, kinds in FLOWS if (sender, receiver) == (peer, role)
                    for kind in kinds]
        sent = [key(rig, kind) for sender, receiver, kinds in FLOWS if (sender, receiver) == (role, peer)
                for kind in kinds]
        if peer == role or not (received or sent):
            continue
        ids = []
        for rule_id, message, flow, keys in (
                (f"{peer}_puts", "put", "ingress", received),  # what this side reads, from that role only
                (f"{peer}_subscribes", "declare_subscriber", "ingress", sent),  # so our publishers match
                (f"own_puts_to_{peer}", "put", "egress", sent),  # what this side writes, to that role only
                (f"own_subscribes_to_{peer}", "declare_subscriber", "egress", received)):
            if keys:
                rules.append(rule(rule_id, message, flow, keys))
                ids.append(rule_id)
        subjects.append({"id": peer, "cert_common_names": [common_name]})
        policies.append({"id": f"{role}_talks_to_{peer}", "rules": ids, "subjects": [peer]})
    return {
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(folder / "ca.pem"),
            "listen_certificate": str(folder / f"{role}.pem"),
            "listen_private_key": str(folder / f"{role}.key"),
            "connect_certificate": str(folder / f"{role}.pem"),
            "connect_private_key": str(folder / f"{role}.key"),
            "enable_mtls": True,
            "verify_name_on_connect": True,
            "close_link_on_expiration": True,
        }}},
        "access_control": {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
                           "policies": policies},
    }


def _write(path: Path, data: bytes, private: bool = False) -> Path:
    """Write ``data`` to ``path``; a private key is created 0600 (never readable by others, not even briefly)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if private:
        os.chmod(path, 0o600)  # whatever the umask
    return path


def main(cfg: SecureConfig) -> int:
    written = write_recipe(cfg.out, cfg.rig, cfg.endpoint, cfg.days, cfg.overwrite)
    folder = cfg.out.resolve()
    for name, path in written.items():
        print(f"wrote {path}{' (0600)' if name.endswith('.key') else ''}")
    print(f"\ncontroller: swingrl rig serve --bundle DIR --rig {cfg.rig} --listen {cfg.endpoint} "
          f"--zenoh-config {folder / 'controller.json5'}")
    print(f"rig:        swingrl rig sim --rig {cfg.rig} --connect {cfg.endpoint} "
          f"--zenoh-config {folder / 'rig.json5'}")
    print(f"cameras:    swingrl rig perceive --calibration FILE --source … --rig {cfg.rig} --connect {cfg.endpoint} "
          f"--zenoh-config {folder / 'camera.json5'}")
    print(f"\nthe controller's machine needs ca.pem, controller.pem, controller.key and controller.json5; the rig's "
          f"ca.pem, rig.pem, rig.key and rig.json5; the cameras' ca.pem, camera.pem, camera.key and camera.json5 (the "
          f".json5 files name the others by absolute path in {folder})")
    return 0
