"""A process's identity on a secured router: paths, credentials and test keys (kb/zenoh/README.md).

A ``--zenoh-config`` file is shared by every process, the router included. Three things make one
file serve them all:

- :func:`resolve_paths`: the file names it gives (TLS certificates and keys, the user/password
  dictionary) are relative to the file's folder, so the system runs from any working directory;
- :func:`apply_credentials`: a session that is not the router authenticates as the user named
  like its process, with that user's password in the dictionary (``transport.auth.usrpwd``),
  unless the file names a user itself; the dictionary itself stays the router's;
- :func:`write_secure_dir` (``layers secure DIR``): a copy of ``kb/zenoh/secure.json5`` with what
  it refers to: ``users.txt`` (a random password per process) and ``certs/`` (a test CA and a
  router certificate for 127.0.0.1 and localhost, from the ``cryptography`` package).

On one host every process can read the dictionary, so the passwords keep out sessions that
were not given the folder, not processes that were; for processes on hosts (or OS users) apart,
give each its own file with its own ``user`` and ``password`` and the router alone the dictionary.
"""

from __future__ import annotations

import datetime
import importlib.resources
import ipaddress
import json
import secrets
import shutil
from pathlib import Path
from typing import Iterable

import zenoh

from layers.suggest import suggest

PATH_KEYS = (
    "transport/link/tls/root_ca_certificate", "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key", "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key", "transport/auth/usrpwd/dictionary_file",
)
"""Settings of a Zenoh configuration that name files."""

DICTIONARY = "transport/auth/usrpwd/dictionary_file"
USERS = ("sim", "speech", "activity", "filter", "reasoner", "sequencer", "recorder", "viz", "launch", "inject")
"""The users of kb/zenoh/secure.json5: one per process that connects to the router."""


class AccessError(ValueError):
    """A secured configuration cannot give a process its identity; names the file and what is wrong."""


def shipped_config() -> Path:
    """kb/zenoh/secure.json5 (installed as ``layers.scenarios.zenoh``)."""
    path = Path(str(importlib.resources.files("layers.scenarios"))) / "zenoh" / "secure.json5"
    if not path.is_file():
        raise AccessError(f"{path}: the shipped secured configuration is missing")
    return path


def _get(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


def resolve_paths(config: zenoh.Config, base: Path) -> None:
    """Make every file name of :data:`PATH_KEYS` in ``config`` absolute, relative to ``base``."""
    for key in PATH_KEYS:
        value = _get(config, key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            config.insert_json5(key, json.dumps(str((base / value).resolve())))


def read_dictionary(path: Path) -> dict[str, str]:
    """Zenoh's user/password dictionary: one ``user:password`` a line (blank lines skipped)."""
    try:
        text = path.read_text()
    except OSError as e:
        raise AccessError(f"{path}: cannot read the user/password dictionary: {e.strerror}") from None
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        user, sep, password = line.partition(":")
        if not sep or not user.strip():
            raise AccessError(f"{path}:{number}: expected 'user:password', got '{line[:40]}'")
        users[user.strip()] = password.strip()
    return users


def apply_credentials(config: zenoh.Config, mode: str, process: str | None, source: Path) -> None:
    """Give a session of ``process`` its identity (module docstring); the router keeps the
    dictionary and the access control.

    ``source`` is the configuration file (for errors). A file that names a user is left as it is.
    """
    if mode == "router":
        return
    # The access control is the router's: in a client it would apply to the client's own link to
    # the router, which authenticates as no user and so matches no subject (everything denied).
    config.insert_json5("access_control/enabled", "false")
    dictionary = _get(config, DICTIONARY)
    if not dictionary:
        return
    config.insert_json5(DICTIONARY, "null")   # a client checks no one: the dictionary is the router's
    if _get(config, "transport/auth/usrpwd/user") is not None or process is None:
        return
    users = read_dictionary(Path(dictionary))
    if process not in users:
        raise AccessError(f"{source}: process '{process}' has no user in {dictionary}{suggest(process, users)} "
                          f"(users: {', '.join(sorted(users))})")
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(process))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(users[process]))


def link_protocol(config_file: str | Path | None) -> str:
    """The link protocol a configuration's endpoints use (``tls`` or ``tcp``): the first of its
    ``transport.link.protocols`` if it restricts them, else ``tcp``."""
    if config_file is None:
        return "tcp"
    try:
        config = zenoh.Config.from_json5(Path(config_file).read_text())
    except OSError as e:
        raise AccessError(f"--zenoh-config: cannot read '{config_file}': {e.strerror}") from None
    except zenoh.ZError as e:
        raise AccessError(f"{config_file}: not a valid Zenoh configuration: {e}") from None
    protocols = _get(config, "transport/link/protocols")
    return protocols[0] if protocols else "tcp"


# -- layers secure DIR ----------------------------------------------------------------------------
def write_dictionary(path: Path, users: Iterable[str] = USERS) -> dict[str, str]:
    """Write a dictionary with a random password (128 bits, URL-safe) per user; mode 0600."""
    table = {user: secrets.token_urlsafe(16) for user in users}
    path.write_text("".join(f"{u}:{p}\n" for u, p in table.items()))
    path.chmod(0o600)
    return table


def write_test_certificates(folder: Path, days: float = 1.0) -> None:
    """A test CA (``ca.pem``) and a router certificate it signs for 127.0.0.1 and localhost
    (``router.pem``, ``router-key.pem``), ECDSA P-256, valid for ``days``."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ModuleNotFoundError:
        raise AccessError("writing test certificates needs the 'cryptography' package "
                          "(pip install -e '.[secure]'), or make them with openssl (kb/zenoh/README.md)") from None
    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def name(common: str):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("layers test CA")).issuer_name(name("layers test CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(name("localhost")).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                        x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    (folder / "ca.pem").write_bytes(ca.public_bytes(pem))
    (folder / "router.pem").write_bytes(cert.public_bytes(pem))
    private = folder / "router-key.pem"
    private.write_bytes(key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    private.chmod(0o600)


def write_secure_dir(folder: str | Path, days: float = 1.0) -> Path:
    """``layers secure DIR``: DIR/secure.json5 (the shipped file), DIR/users.txt, DIR/certs/; the
    configuration's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    config = folder / "secure.json5"
    shutil.copyfile(shipped_config(), config)
    write_dictionary(folder / "users.txt")
    write_test_certificates(folder / "certs", days)
    return config
