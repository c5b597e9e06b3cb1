"""Per-member signing keys (Ed25519): each of the world and the agents signs what it sends
with its own private key, and every receiver checks a message against the public key of the
sender it claims, so that no member can sign as another (with the shared HMAC key of
``comms.auth = "hmac"`` any member can).

The orchestrator makes the run's keys (:func:`make_keyrings`) and gives each process its
:class:`Keyring`: its own private key and every member's public key, through the environment
for the processes it starts and as a file (mode 600) for an agent on another host. A restarted
agent keeps its identity: its new process gets the same keyring.
"""

from __future__ import annotations

import json

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import (
    Ed25519PrivateKey,
    Ed25519PublicKey,
)

__all__ = ["Keyring", "make_keyrings"]

SIGNATURE_BYTES = 64

# Signatures already found good, (sender's public key, signature, signed bytes) -> None, for
# every keyring of this process: a team in one process delivers each
# team message to M - 1 endpoints, which then check it once between them, not M - 1 times.
# Only good ones are kept, and a key holds the bytes whole, so a forged or altered message
# is checked (and rejected) every time; a replayed one, whose signature is good, is dropped
# by its sequence number as before (comms/base.py).
_GOOD: dict[tuple[bytes, bytes, bytes], None] = {}
_GOOD_MAX = 1024           # entries (about 1 MB); when full it starts afresh


class Keyring:
    """One member's keys: its node, its private key (None: it can only check) and every
    member's public key (node -> key)."""

    def __init__(self, node: int | str, private: Ed25519PrivateKey | None,
                 public: dict) -> None:
        self.node = node
        self.private = private
        self.public = public
        self._sign = private.sign if private is not None else None
        self._verifiers = {n: (k.verify, k.public_bytes(serialization.Encoding.Raw,
                                                        serialization.PublicFormat.Raw))
                           for n, k in public.items()}

    def sign(self, data: bytes) -> bytes:
        """The 64-byte Ed25519 signature of ``data`` by this member."""
        if self._sign is None:
            raise ValueError(f"node {self.node!r} holds no private key")
        return self._sign(data)

    def verify(self, src, signature: bytes, data: bytes) -> str | None:
        """None if ``signature`` is ``src``'s over ``data``, else the reason it is not (a
        signature this process found good before is not checked again: ``_GOOD``)."""
        entry = self._verifiers.get(src) if type(src) in (int, str) else None
        if entry is None:
            return f"no public key for sender {src!r}"
        check, public = entry
        seen = (public, bytes(signature), bytes(data))
        if seen in _GOOD:
            return None
        try:
            check(signature, data)
        except InvalidSignature:
            return f"authentication failed (bad signature of {src!r})"
        if len(_GOOD) >= _GOOD_MAX:
            _GOOD.clear()       # (atomic, unlike dropping the oldest, with threads about)
        _GOOD[seen] = None
        return None

    def to_text(self) -> str:
        """This keyring as JSON text (the private key in it: keep it as a secret)."""
        raw = serialization.Encoding.Raw
        priv = None if self.private is None else self.private.private_bytes(
            raw, serialization.PrivateFormat.Raw, serialization.NoEncryption()).hex()
        return json.dumps({"node": self.node, "private": priv,
                           "public": {str(n): k.public_bytes(
                               raw, serialization.PublicFormat.Raw).hex()
                               for n, k in self.public.items()}})

    @classmethod
    def from_text(cls, text: str) -> Keyring:
        """The keyring :meth:`to_text` wrote; ValueError naming what is wrong."""
        try:
            doc = json.loads(text)
            priv = doc["private"]
            private = None if priv is None else Ed25519PrivateKey.from_private_bytes(
                bytes.fromhex(priv))
            public = {(int(n) if n.isdigit() else n): Ed25519PublicKey.from_public_bytes(
                bytes.fromhex(h)) for n, h in doc["public"].items()}
            node = doc["node"]
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"not a searchtrack keyring: {exc}") from None
        return cls(node, private, public)


def make_keyrings(n_agents: int) -> dict:
    """Fresh keys for the world and agents 0 .. n-1: node -> its :class:`Keyring`."""
    nodes = ["world", *range(n_agents)]
    private = {n: Ed25519PrivateKey.generate() for n in nodes}
    public = {n: k.public_key() for n, k in private.items()}
    return {n: Keyring(n, private[n], public) for n in nodes}
