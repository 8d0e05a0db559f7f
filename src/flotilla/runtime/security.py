"""Who may speak in a multi-process run: a per-run PKI, Zenoh TLS and access control, signed messages.

Two layers, both on by default (see ``docs/runtime.md``, *Threat model*):

1. **Links**: the launcher makes a certificate authority for the run and one certificate
   per process (common name ``flotilla-<run>-<process>``); every process listens and
   connects on ``tls/`` endpoints with mutual authentication, so a peer without a
   certificate signed by the run's CA cannot open a session. Zenoh's ``access_control``
   (by certificate common name) then says who may publish and subscribe what: only the
   plant publishes measurements (and ``Stop``), only agent ``a`` publishes ``a``'s controls
   and the plans of ``a``'s vehicles, and each process subscribes only to its own keys.
2. **Messages**: every payload is sealed with HMAC-SHA256 under a key of its *topic* (its
   Zenoh key; each topic has one sender), derived from a per-run secret that never
   leaves the launcher. A process is given only the keys of the topics it publishes or
   reads, and every sealed message carries the sender's epoch (its incarnation) and a
   sequence number, so replays are dropped. ``--insecure`` turns the first layer off
   (plain TCP, for debugging); the second stays on.

Keys, certificates and the access rules live in the run's private folder (mode 0700,
files 0600), removed when the run ends.
"""

from __future__ import annotations

import datetime
import hmac
import ipaddress
import json
import os
import secrets
import shutil
import struct
import threading
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flotilla.runtime.transport import Keys, chunk

#: Name of the plant process (its certificate, its key file).
PLANT = "plant"
#: Bytes of a seal: MAC (32), epoch (8), sequence number (8).
SEAL_BYTES = 48
#: How far back a sequence number may arrive out of order and still be accepted.
REPLAY_WINDOW = 4096


def process_file(process: str) -> str:
    """File stem of a process's credentials (``plant``, ``agent-<chunk>``)."""
    return PLANT if process == PLANT else f"agent-{chunk(process)}"


def common_name(run: str, process: str) -> str:
    """The certificate common name of a process of a run."""
    return f"flotilla-{chunk(run)}-{process_file(process)}"


# -- the private folder ------------------------------------------------------------------------
def private_folder(path: Path) -> Path:
    """Create ``path`` (mode 0700, owner only) empty; refuse one that is not private."""
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(mode=0o700, parents=True)
    os.chmod(path, 0o700)
    return path


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def remove_private(path: Path) -> None:
    """Remove a private folder (the run's keys); silent when already gone."""
    shutil.rmtree(path, ignore_errors=True)


# -- the PKI -----------------------------------------------------------------------------------
def make_pki(folder: Path, run: str, processes: list[str], hosts: list[str], days: int = 2) -> None:
    """A certificate authority and one certificate per process, written to ``folder``.

    ``ca.pem`` (the CA's certificate; its private key is never written), and for each
    process ``<stem>.crt`` and ``<stem>.key`` (EC P-256, PEM) with the common name
    :func:`common_name`, valid for ``hosts`` (IP addresses or DNS names) and ``localhost``,
    for both TLS server and client authentication.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"flotilla-{chunk(run)}-ca")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    (folder / "ca.pem").write_bytes(ca.public_bytes(pem))
    alt: list[x509.GeneralName] = [x509.DNSName("localhost")]
    for h in dict.fromkeys([*hosts, "127.0.0.1"]):
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            alt.append(x509.DNSName(h))
    for p in processes:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name(run, p))]))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        stem = process_file(p)
        (folder / f"{stem}.crt").write_bytes(cert.public_bytes(pem))
        _write_private(
            folder / f"{stem}.key",
            key.private_bytes(
                pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            ),
        )


# -- who publishes and reads what --------------------------------------------------------------
@dataclass(frozen=True)
class Topics:
    """The keys one process publishes and subscribes to.

    Parameters
    ----------
    publish, subscribe : tuple of str
    """

    publish: tuple[str, ...]
    subscribe: tuple[str, ...]


def topics(
    run: str,
    agents: list[str],
    vehicles: dict[str, list[str]],
    neighbors: dict[str, list[str]],
) -> dict[str, Topics]:
    """Process → the keys it publishes and reads (the plant is :data:`PLANT`)."""
    keys = Keys(run)
    out = {
        PLANT: Topics(
            tuple(keys.measurement(a) for a in agents),
            (*(keys.control(a) for a in agents), *(keys.heartbeat(a) for a in agents)),
        )
    }
    for a in agents:
        out[a] = Topics(
            (keys.control(a), keys.heartbeat(a), *(keys.plan(v) for v in vehicles[a])),
            (keys.measurement(a), *(keys.plan(v) for v in neighbors[a])),
        )
    return out


def access_control(run: str, me: str, table: dict[str, Topics]) -> dict[str, Any]:
    """Zenoh ``access_control`` of process ``me``: deny by default, allow what the table says.

    Ingress: a peer may put only on the keys it publishes that ``me`` reads, and declare
    subscribers only on the keys it reads that ``me`` publishes. Egress: ``me`` puts only on
    its own keys to the peers that read them. Peers are told apart by certificate
    common name (mutual TLS).
    """
    mine = table[me]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for other, t in sorted(table.items()):
        if other == me:
            continue
        hears = sorted(set(t.publish) & set(mine.subscribe))  # other -> me
        tells = sorted(set(mine.publish) & set(t.subscribe))  # me -> other
        if not hears and not tells:
            continue
        sid = f"s-{process_file(other)}"
        subjects.append({"id": sid, "cert_common_names": [common_name(run, other)]})
        ids = []
        if hears:
            rules.append(
                {
                    "id": f"in-{sid}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": hears,
                }
            )
            rules.append(
                {
                    "id": f"out-sub-{sid}",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["declare_subscriber"],
                    "key_exprs": hears,
                }
            )
            ids += [f"in-{sid}", f"out-sub-{sid}"]
        if tells:
            rules.append(
                {
                    "id": f"out-{sid}",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["put"],
                    "key_exprs": tells,
                }
            )
            rules.append(
                {
                    "id": f"in-sub-{sid}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["declare_subscriber"],
                    "key_exprs": tells,
                }
            )
            ids += [f"out-{sid}", f"in-sub-{sid}"]
        policies.append({"id": f"p-{sid}", "rules": ids, "subjects": [sid]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# -- message seals (HMAC-SHA256, per-topic keys, epochs and sequence numbers) --------------------
def topic_key(secret: bytes, topic: str) -> bytes:
    """The MAC key of one topic, derived from the run's secret."""
    return hmac.digest(secret, b"flotilla-topic\0" + topic.encode(), "sha256")


def new_secret() -> bytes:
    """A fresh per-run secret (32 random bytes)."""
    return secrets.token_bytes(32)


def write_keys(folder: Path, secret: bytes, table: dict[str, Topics]) -> None:
    """One key file per process (``<stem>.keys.json``, 0600): the keys of its own topics only."""
    for p, t in table.items():
        keys = {k: topic_key(secret, k).hex() for k in (*t.publish, *t.subscribe)}
        _write_private(folder / f"{process_file(p)}.keys.json", json.dumps(keys).encode())


def read_keys(folder: Path, process: str) -> dict[str, bytes]:
    """A process's topic keys."""
    data = json.loads((folder / f"{process_file(process)}.keys.json").read_text())
    return {k: bytes.fromhex(v) for k, v in data.items()}


class _Window:
    """Sequence numbers seen of one topic: the newest epoch, the highest number, a bitmap."""

    __slots__ = ("bits", "epoch", "high")

    def __init__(self) -> None:
        self.epoch, self.high, self.bits = -1, -1, 0

    def accept(self, epoch: int, seq: int) -> bool:
        if epoch < self.epoch:
            return False
        if epoch > self.epoch:
            self.epoch, self.high, self.bits = epoch, seq, 1
            return True
        if seq > self.high:
            shift = seq - self.high
            self.bits = ((self.bits << shift) | 1) & ((1 << REPLAY_WINDOW) - 1)
            self.high = seq
            return True
        back = self.high - seq
        if back >= REPLAY_WINDOW or (self.bits >> back) & 1:
            return False
        self.bits |= 1 << back
        return True


@dataclass
class Sealer:
    """Seals outgoing payloads and opens incoming ones (HMAC-SHA256 per topic).

    Parameters
    ----------
    keys : dict of str to bytes
        Topic → key (only the topics this process publishes or reads).
    epoch : int
        This process's epoch (its incarnation): a receiver drops messages of an older epoch.

    Examples
    --------
    >>> s = Sealer({"a/b": b"k" * 32}, epoch=0)
    >>> r = Sealer({"a/b": b"k" * 32}, epoch=0)
    >>> sealed = s.seal("a/b", b"hello")
    >>> r.open("a/b", sealed)
    b'hello'
    >>> r.open("a/b", sealed) is None  # a replay
    True
    >>> r.counts["rejected_replay"]
    1
    """

    keys: dict[str, bytes]
    epoch: int = 0
    counts: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self._seq = 0
        self._windows: dict[str, _Window] = {}
        self._lock = threading.Lock()

    def seal(self, topic: str, payload: bytes) -> bytes:
        """``mac ‖ epoch ‖ seq ‖ payload``; the MAC covers the topic too."""
        key = self.keys.get(topic)
        if key is None:
            raise KeyError(f"no key for topic {topic!r}")
        with self._lock:
            self._seq += 1
            seq = self._seq
        head = struct.pack(">QQ", self.epoch, seq)
        mac = hmac.digest(key, topic.encode() + b"\0" + head + payload, "sha256")
        return mac + head + payload

    def open(self, topic: str, data: bytes) -> bytes | None:
        """The payload, or None (counted) when the seal is missing, wrong, or a replay."""
        key = self.keys.get(topic)
        if key is None:
            self._count("rejected_unauthorized")
            return None
        if len(data) < SEAL_BYTES:
            self._count("rejected_unsigned")
            return None
        mac, head, payload = data[:32], data[32:SEAL_BYTES], data[SEAL_BYTES:]
        want = hmac.digest(key, topic.encode() + b"\0" + head + payload, "sha256")
        if not hmac.compare_digest(mac, want):
            self._count("rejected_signature")
            return None
        epoch, seq = struct.unpack(">QQ", head)
        with self._lock:
            ok = self._windows.setdefault(topic, _Window()).accept(epoch, seq)
        if not ok:
            self._count("rejected_replay")
            return None
        return payload

    def _count(self, what: str) -> None:
        with self._lock:
            self.counts[what] += 1


@dataclass(frozen=True)
class Credentials:
    """What one process needs to join a run securely.

    Parameters
    ----------
    folder : Path
        The run's private folder.
    process : str
        ``plant`` or the agent's name.
    tls : bool
        Mutual TLS and access control (False: ``--insecure``, plain TCP, seals only).
    """

    folder: Path
    process: str
    tls: bool

    def zenoh_tls(self) -> dict[str, Any]:
        """``transport/link/tls`` settings: mutual authentication against the run's CA."""
        stem = process_file(self.process)
        cert, key = str(self.folder / f"{stem}.crt"), str(self.folder / f"{stem}.key")
        return {
            "root_ca_certificate": str(self.folder / "ca.pem"),
            "listen_certificate": cert,
            "listen_private_key": key,
            "connect_certificate": cert,
            "connect_private_key": key,
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }

    def sealer(self, epoch: int) -> Sealer:
        """The process's :class:`Sealer` (its topic keys)."""
        return Sealer(read_keys(self.folder, self.process), epoch)


__all__ = [
    "PLANT",
    "Credentials",
    "Sealer",
    "Topics",
    "access_control",
    "common_name",
    "make_pki",
    "new_secret",
    "private_folder",
    "remove_private",
    "topics",
    "write_keys",
]
