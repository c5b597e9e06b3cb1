"""Transport security for runs across hosts: a certificate authority of the run's own and a
certificate for the world and each agent (``searchtrack keys --out DIR``), for Zenoh's TLS
with mutual authentication (``searchtrack run --tls DIR``).

Every session then proves its identity to the router before it can say anything: a session
without a certificate signed by this CA (a rogue process on the network, or on loopback)
cannot join the run at all, whatever it would publish. The certificates' common names are
``world`` and ``agent<j>``. Keys are ECDSA P-256 (what every TLS stack takes); private keys
are written with mode 600, and the CA's own key stays in DIR to make more certificates later.
"""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["access_control", "certificate_hosts", "make_certificates", "member_name",
           "tls_settings"]

_DAYS = 365


def member_name(node: int | str) -> str:
    """The common name of a member's certificate: ``world`` or ``agent<j>``."""
    return "world" if node == "world" else f"agent{int(node)}"


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(key, path: Path) -> None:
    path.touch(mode=0o600)
    path.chmod(0o600)
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                       serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def make_certificates(out: str | Path, n_agents: int, hosts: list[str] | None = None) -> dict:
    """Write ``ca.pem`` (+ ``ca.key``), ``world.pem``/``world.key`` (valid for ``localhost``,
    127.0.0.1 and every name or address in ``hosts``: where agents will reach the world) and
    ``agent<j>.pem``/``agent<j>.key`` for j < ``n_agents`` into ``out``; returns name -> path
    of what it wrote."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name("searchtrack run CA"))
          .issuer_name(_name("searchtrack run CA")).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start)
          .not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                       crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False,
                                       decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    written = {"ca": out / "ca.pem"}
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_key(ca_key, out / "ca.key")
    names = {"world": ["localhost", "127.0.0.1", *(hosts or [])]}
    names.update({member_name(j): [member_name(j)] for j in range(n_agents)})
    for cn, sans in names.items():
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                               critical=True)
                .add_extension(x509.SubjectAlternativeName([_san(h) for h in
                                                            dict.fromkeys(sans)]),
                               critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        (out / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_key(key, out / f"{cn}.key")
        written[cn] = out / f"{cn}.pem"
    return written


def tls_settings(directory: str | Path, node: int | str, listen: bool) -> dict:
    """The Zenoh settings (slash path -> value) for ``node``'s session with the certificates
    in ``directory``: mutual TLS, the run's CA as the only root; ValueError naming a missing
    file."""
    d = Path(directory)
    cn = member_name(node)
    files = {"ca": d / "ca.pem", "cert": d / f"{cn}.pem", "key": d / f"{cn}.key"}
    for what, path in files.items():
        if not path.exists():
            raise ValueError(f"--tls {directory}: no {path.name} there (the {what} of {cn}; "
                             f"make them with searchtrack keys --out {directory})")
    side = "listen" if listen else "connect"
    return {"transport/link/tls/root_ca_certificate": str(files["ca"]),
            f"transport/link/tls/{side}_certificate": str(files["cert"]),
            f"transport/link/tls/{side}_private_key": str(files["key"]),
            "transport/link/tls/enable_mtls": True}


def certificate_hosts(directory: str | Path, node: int | str = "world") -> list[str]:
    """The names and addresses ``node``'s certificate in ``directory`` is valid for (the
    world's: ``searchtrack keys --host``, with ``localhost`` and 127.0.0.1)."""
    cert = x509.load_pem_x509_certificate(
        (Path(directory) / f"{member_name(node)}.pem").read_bytes())
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [*san.get_values_for_type(x509.DNSName),
            *(str(a) for a in san.get_values_for_type(x509.IPAddress))]


_ALL = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
        "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def access_control(prefix: str, n_agents: int) -> dict:
    """The world router's access-control list for a run over mutual TLS: what reaches the
    router from agent j's session (its certificate's common name ``agent<j>``) may only be
    publications on the run's message keys (``<prefix>/to/...``) and a liveliness token of
    its own (``<prefix>/alive/a<j>/...``); subscriptions and the recovery's queries and
    replies are let through. Everything else an agent sends is denied: a token in the
    world's or a teammate's name, a publication outside the run's keys. (Who a message is
    from is the signatures' business: the keys name the receiver.)"""
    rules = [
        {"id": "send", "messages": ["put", "delete"], "flows": ["ingress"],
         "permission": "allow",   # (and the advanced publishers' heartbeats, @adv)
         "key_exprs": [f"{prefix}/to/**", f"{prefix}/to/**/@adv/**"]},
        {"id": "listen", "messages": ["declare_subscriber", "declare_liveliness_subscriber",
                                      "query", "reply", "declare_queryable",
                                      "liveliness_query"],
         "flows": ["ingress"], "permission": "allow",
         "key_exprs": ["**", "**/@adv/**", "@adv/**"]},
        {"id": "deliver", "messages": _ALL, "flows": ["egress"], "permission": "allow",
         "key_exprs": ["**", "**/@adv/**", "@adv/**"]},
    ]
    subjects, policies = [], []
    for j in range(n_agents):
        rules.append({"id": f"token{j}", "messages": ["liveliness_token"],
                      "flows": ["ingress"], "permission": "allow",
                      "key_exprs": [f"{prefix}/alive/a{j}/**"]})
        subjects.append({"id": f"agent{j}", "cert_common_names": [member_name(j)]})
        policies.append({"rules": ["send", "listen", "deliver", f"token{j}"],
                         "subjects": [f"agent{j}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
