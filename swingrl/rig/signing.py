"""Ed25519 signatures of bundles, so that an edited bundle runs only if someone holding the key signed it again.

``swingrl rig keygen --out DIR`` makes a key pair (``bundle_signing.key``, readable by its owner only, and
``bundle_signing.pub``); ``swingrl export --sign KEY`` signs the bundle it writes, ``swingrl rig sign --bundle
DIR --key KEY`` signs one again after an edit (of its supervisor limits, say); ``load_bundle(DIR, trust=PUB)``
and ``swingrl rig serve --trust PUB`` load only a bundle signed by that key over exactly its current files.

The signature is ``signature.json`` in the bundle: the fingerprint of the signing key (SHA-256 of its 32 raw
bytes), the SHA-256 of every other file of the bundle (``controller.json`` included, so the manifest it holds is
covered too), and the Ed25519 signature over the canonical document of those two (:func:`document`). A file
edited, added, removed or swapped after signing no longer matches the list; a list edited to match needs a new
signature, which needs the private key.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

SIGNATURE_FILE = "signature.json"
FORMAT = "swingrl-bundle-signature"
VERSION = 1
ALGORITHM = "ed25519"
PRIVATE_KEY_FILE, PUBLIC_KEY_FILE = "bundle_signing.key", "bundle_signing.pub"


# ---------------------------------------------------------------------------------------------- keys
def fingerprint(public_key) -> str:
    """SHA-256 (hex) of the raw Ed25519 public key: what a signature names and a rig checks against."""
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    return hashlib.sha256(public_key.public_bytes(Encoding.Raw, PublicFormat.Raw)).hexdigest()


def _read_key_file(path: Path, what: str) -> bytes:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path} does not exist or is not a file")
    return path.read_bytes()


def load_private_key(path: str | Path):
    """The Ed25519 private key in the PEM file ``path`` (unencrypted, as `swingrl rig keygen` writes it)."""
    from cryptography.exceptions import UnsupportedAlgorithm
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    data = _read_key_file(path, "signing key")
    try:
        key = load_pem_private_key(data, password=None)
    except TypeError:
        raise ValueError(f"signing key {path} is encrypted; give an unencrypted Ed25519 private key in PEM "
                         "(`swingrl rig keygen`)") from None
    except (ValueError, UnsupportedAlgorithm):
        hint = " (that is a public key; signing needs the private one)" if b"PUBLIC KEY" in data else ""
        raise ValueError(f"signing key {path} is not a PEM private key{hint}; make one with `swingrl rig "
                         "keygen`") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise ValueError(f"signing key {path} is a {type(key).__name__.lstrip('_')}, not an Ed25519 key; make one "
                         "with `swingrl rig keygen`")
    return key


def load_public_key(path: str | Path):
    """The Ed25519 public key in the PEM file ``path`` (`swingrl rig keygen`'s ``bundle_signing.pub``)."""
    from cryptography.exceptions import UnsupportedAlgorithm
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    from cryptography.hazmat.primitives.serialization import load_pem_public_key

    data = _read_key_file(path, "trusted key")
    try:
        key = load_pem_public_key(data)
    except (ValueError, UnsupportedAlgorithm):
        hint = " (that is a private key: give its public half, the .pub file)" if b"PRIVATE KEY" in data else ""
        raise ValueError(f"trusted key {path} is not a PEM public key{hint}") from None
    if not isinstance(key, Ed25519PublicKey):
        raise ValueError(f"trusted key {path} is a {type(key).__name__.lstrip('_')}, not an Ed25519 key")
    return key


# ---------------------------------------------------------------------------------------------- signatures
def document(files: dict[str, str], key_fingerprint: str) -> bytes:
    """The bytes that are signed: the key's fingerprint and every file's SHA-256, as JSON with sorted keys, no
    whitespace and ASCII only, so the signer and the verifier build the same bytes from the same facts."""
    body = {"format": FORMAT, "version": VERSION, "algorithm": ALGORITHM, "key": key_fingerprint,
            "files": dict(sorted(files.items()))}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode("ascii")


def _shown(name: str) -> str:
    """A file name as a one-line message may show it."""
    return name if name.isprintable() else repr(name)


def _signed_files(digests: dict[str, str]) -> dict[str, str]:
    return {name: digest for name, digest in sorted(digests.items()) if name != SIGNATURE_FILE}


def write_signature(directory: str | Path, private_key, digests: dict[str, str]) -> Path:
    """Sign the files whose SHA-256 are ``digests`` (name -> hex; a ``signature.json`` among them is left out)
    and write ``signature.json`` into ``directory``; returns its path."""
    files, key = _signed_files(digests), fingerprint(private_key.public_key())
    signature = private_key.sign(document(files, key))
    record = {"format": FORMAT, "version": VERSION, "algorithm": ALGORITHM, "key": key, "files": files,
              "signature": base64.b64encode(signature).decode("ascii")}
    path = Path(directory) / SIGNATURE_FILE
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def verify(label: str, signature: bytes | None, digests: dict[str, str], public_key) -> None:
    """ValueError in one line unless ``signature`` (the bytes of ``signature.json``, None if absent) is
    ``public_key``'s signature over exactly the files whose SHA-256 are ``digests``. ``label``: the bundle, for
    the message."""
    from cryptography.exceptions import InvalidSignature

    trusted = fingerprint(public_key)
    if signature is None:
        raise ValueError(f"bundle {label} is not signed (no {SIGNATURE_FILE}) but a trusted key was given: sign it "
                         "with `swingrl export --sign KEY` or `swingrl rig sign`")
    try:
        record = json.loads(signature.decode("utf-8"))
        ok = (isinstance(record, dict) and record.get("format") == FORMAT and record.get("version") == VERSION
              and record.get("algorithm") == ALGORITHM and isinstance(record.get("key"), str)
              and len(record["key"]) == 64 and all(c in "0123456789abcdef" for c in record["key"])
              and isinstance(record.get("files"), dict) and isinstance(record.get("signature"), str)
              and all(isinstance(k, str) and isinstance(v, str) for k, v in record["files"].items()))
    except (UnicodeDecodeError, json.JSONDecodeError):
        ok = False
    if not ok:
        raise ValueError(f"{label}/{SIGNATURE_FILE} is not a {FORMAT} version {VERSION} ({ALGORITHM})")
    if record["key"] != trusted:
        raise ValueError(f"bundle {label} is signed by the key {record['key']}, not by the trusted key {trusted}")
    files, signed = _signed_files(digests), record["files"]
    changes = ([f"{_shown(name)} changed" for name in files if name in signed and signed[name] != files[name]]
               + [f"{_shown(name)} added" for name in files if name not in signed]
               + [f"{_shown(name)} removed" for name in signed if name not in files])
    if changes:
        raise ValueError(f"bundle {label} is not the bundle that was signed ({', '.join(changes)}); if the edit is "
                         "meant, sign it again (`swingrl rig sign`)")
    try:
        public_key.verify(base64.b64decode(record["signature"], validate=True), document(files, trusted))
    except (InvalidSignature, binascii.Error, ValueError):
        raise ValueError(f"{label}/{SIGNATURE_FILE} holds no valid signature by the trusted key {trusted}: the "
                         "signature was forged or damaged") from None


# ---------------------------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class KeygenConfig:
    """Where to write a new bundle-signing key pair."""

    out: Path
    """A directory for bundle_signing.key (the private key, mode 0600: keep it off the rig) and
    bundle_signing.pub (the public key, for `swingrl rig serve --trust`)."""


def keygen(cfg: KeygenConfig) -> int:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import (Encoding, NoEncryption, PrivateFormat,
                                                              PublicFormat)

    private_file, public_file = cfg.out / PRIVATE_KEY_FILE, cfg.out / PUBLIC_KEY_FILE
    taken = [p.name for p in (private_file, public_file) if p.exists() or p.is_symlink()]
    if taken:
        raise ValueError(f"--out {cfg.out} already holds {', '.join(taken)}; a key pair is never overwritten")
    key = Ed25519PrivateKey.generate()
    cfg.out.mkdir(parents=True, exist_ok=True)
    # created 0600 and exclusively: the private key is never readable by others, not even for an instant
    fd = os.open(private_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption()))
    public_file.write_bytes(key.public_key().public_bytes(Encoding.PEM, PublicFormat.SubjectPublicKeyInfo))
    print(f"wrote {private_file} (private, 0600) and {public_file}: key {fingerprint(key.public_key())}")
    return 0
