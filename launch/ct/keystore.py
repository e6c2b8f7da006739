"""`ct-keystore`: an SROS2 keystore for the suite, with permissions generated from the graph the nodes declare.

    ct-keystore create ~/ct_keystore          # CA, governance, one enclave per node + /ct/client
    ct-keystore policy -o ct_policy.xml       # the same graph as an sros2 policy (for `ros2 security`)
    ct-keystore check ~/ct_keystore           # signatures, certificates and permissions vs the graph

The files, their layout and their XML are the ones `ros2 security create_keystore` /
`create_enclave` / `create_permission` (sros2, Jazzy) write, made here with the `cryptography`
package so that installs without ROS 2 (the PyPI wheels have no sros2) get the same keystore:

    <keystore>/public/ca.cert.pem                 identity_ca.cert.pem, permissions_ca.cert.pem -> ca.cert.pem
    <keystore>/private/ca.key.pem                 identity_ca.key.pem, permissions_ca.key.pem -> ca.key.pem
    <keystore>/enclaves/governance.xml, governance.p7s
    <keystore>/enclaves/ct/<node>/cert.pem, key.pem, permissions.xml, permissions.p7s,
                                  identity_ca.cert.pem, permissions_ca.cert.pem, governance.p7s (symlinks)

Keys are prime256v1 (DDS-Security 9.3.1), certificates valid from a day ago for ten years, the
.p7s files S/MIME detached signatures (SHA-256, text) by the permissions CA, as sros2 makes them.
Two differences, both deliberate: private keys are written mode 0600 (sros2 leaves them to the
umask), and an existing keystore is reused (CA, enclave keys kept; permissions regenerated from
the current graph) instead of `create_keystore`'s "already exists" error. A folder that is not a
keystore is never written into unless it is empty.

ROS-free: the graph comes from the node packages' name constants (`suite_graph`), no node runs.
"""
from __future__ import annotations

import argparse
import datetime
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

# One enclave per node of the suite, named after the node (`--ros-args --enclave /ct/<node>`), and one
# for the tools' in-process clients (ct-scan-rig, ct-demo).
NODE_ENCLAVES = {name: f"/ct/{name}" for name in
                 ("turntable", "camera", "scanner", "reconstructor", "interpolator", "contact_replay")}
CLIENT_ENCLAVE = "/ct/client"
CA_COMMON_NAME = "sros2CA"  # sros2's default CA name
CERT_DAYS = 3650
DEFAULT_DOMAIN_ENV = "ROS_DOMAIN_ID"
KEYSTORE_ENV = "ROS_SECURITY_KEYSTORE"
# rmw_fastrtps_cpp (the suite's RMW) and the other Tier-1 RMWs publish the ROS graph on this topic;
# sros2 grants it to every enclave for them.
ROS_DISCOVERY_TOPIC = "ros_discovery_info"

# What rclpy gives every node: its log and parameter-event publishers and its parameter and
# type-description services (`~/` = the node's own name).
NODE_PUBLISHES = ("/parameter_events", "/rosout")
NODE_SERVICES = ("~/describe_parameters", "~/get_parameter_types", "~/get_parameters", "~/get_type_description",
                 "~/list_parameters", "~/set_parameters", "~/set_parameters_atomically")
# What the client enclave may ask of a node: read its parameters and types, not change them
# (a running node's parameters are set at start, from the launch files).
CLIENT_NODE_REQUESTS = ("describe_parameters", "get_parameter_types", "get_parameters", "get_type_description",
                        "list_parameters")
# The in-process clients of the suite's tools (ct-scan-rig, ct-demo): their own node entities.
CLIENT_NODES = ("ct_scan_rig_client", "ct_demo", "ct_demo_domain_probe")


class KeystoreError(Exception):
    """A keystore cannot be created or does not check out; the message names the file and the problem."""


@dataclass(frozen=True)
class NodeGraph:
    """What one node declares on the ROS graph (names as in the node's code; `~/` is the node's own)."""

    node: str
    enclave: str
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    reply: tuple[str, ...] = ()  # services it serves
    request: tuple[str, ...] = ()  # services it calls
    execute: tuple[str, ...] = ()  # actions it serves
    call: tuple[str, ...] = ()  # actions it calls
    standard: bool = True  # add NODE_PUBLISHES / NODE_SERVICES (every rclpy node has them)
    extra_profiles: tuple[NodeGraph, ...] = field(default=(), compare=False)

    def resolved(self, kind: str) -> tuple[str, ...]:
        """The fully qualified names of one kind (publish, subscribe, reply, request, execute, call)."""
        names = list(getattr(self, kind))
        if self.standard and kind == "publish":
            names += NODE_PUBLISHES
        if self.standard and kind == "reply":
            names += NODE_SERVICES
        return tuple(sorted({resolve_name(n, self.node) for n in names}))


def resolve_name(name: str, node: str, namespace: str = "/") -> str:
    """A topic/service/action name as rcl expands it for `node` in `namespace` (`~/x`, relative, absolute)."""
    ns = namespace if namespace.endswith("/") else namespace + "/"
    if name.startswith("/"):
        return name
    if name.startswith("~/"):
        return f"{ns}{node}/{name[2:]}"
    return ns + name


def suite_graph() -> list[NodeGraph]:
    """Every node of the suite and the client enclave, from the node packages' name constants."""
    from ct_capture import topics as t
    from ct_interpolate import convert
    from ct_interpolate.node import NODE_NAME as INTERPOLATOR
    from ct_interpolate.replay import NODE_NAME as REPLAY

    live = t.camera_topics()  # the camera's live names (the bag's canonical names are not on the graph)
    camera_topics = (live.color, live.depth, live.color_info, live.depth_info, live.points)
    contact_topics = (convert.FRAMES_TOPIC, convert.MARKERS_TOPIC, convert.SERIES_TOPIC)
    interpolator_services = ("~/interpolate", "~/get_contact_frame", "~/play", "~/stop")
    e = NODE_ENCLAVES
    nodes = [
        NodeGraph("turntable", e["turntable"], publish=(t.JOINT_STATES_TOPIC,), execute=(t.ROTATE_ACTION,),
                  reply=(t.REBOOT_SERVICE,)),
        NodeGraph("camera", e["camera"], publish=camera_topics, subscribe=(t.JOINT_STATES_TOPIC,)),
        NodeGraph("scanner", e["scanner"], subscribe=camera_topics + (t.JOINT_STATES_TOPIC,),
                  execute=(t.SCAN_ACTION,), call=(t.ROTATE_ACTION,)),
        NodeGraph("reconstructor", e["reconstructor"], execute=("~/reconstruct",)),
        NodeGraph(INTERPOLATOR, e[INTERPOLATOR], publish=contact_topics, reply=interpolator_services),
        NodeGraph(REPLAY, e[REPLAY], publish=contact_topics),
    ]
    served_services = [resolve_name(s, n.node) for n in nodes for s in n.reply]
    parameter_reads = [f"/{n.node}/{s}" for n in nodes for s in CLIENT_NODE_REQUESTS]
    client_use = NodeGraph(
        "*", CLIENT_ENCLAVE, standard=False,
        subscribe=tuple(sorted({resolve_name(p, n.node) for n in nodes for p in n.publish})),
        request=tuple(served_services + parameter_reads),
        call=tuple(sorted({resolve_name(a, n.node) for n in nodes for a in n.execute})))
    own = tuple(NodeGraph(name, CLIENT_ENCLAVE) for name in CLIENT_NODES)
    client = NodeGraph(CLIENT_NODES[0], CLIENT_ENCLAVE, extra_profiles=own[1:] + (client_use,))
    return nodes + [client]


def enclave_profiles(graph: NodeGraph) -> list[NodeGraph]:
    """The profiles of one enclave: the node's own, then any extra ones (the client's tools)."""
    return [graph, *graph.extra_profiles]


# -- sros2's policy and permissions formats ------------------------------------------------------
_KINDS = (("topics", "topic", ("publish", "subscribe")), ("services", "service", ("reply", "request")),
          ("actions", "action", ("call", "execute")))


def policy_xml(graphs: list[NodeGraph]) -> str:
    """The graph as an sros2 policy (format 0.2.0): input of `ros2 security generate_artifacts -p`."""
    root = ET.Element("policy", version="0.2.0")
    enclaves = ET.SubElement(root, "enclaves")
    for graph in sorted(graphs, key=lambda g: g.enclave):
        profiles = ET.SubElement(ET.SubElement(enclaves, "enclave", path=graph.enclave), "profiles")
        for prof in enclave_profiles(graph):
            profile = ET.SubElement(profiles, "profile", ns="/", node=prof.node)
            for group, item, modes in _KINDS:
                for mode in modes:
                    names = prof.resolved(mode)
                    if names:
                        element = ET.SubElement(profile, group, {mode: "ALLOW"})
                        for name in names:
                            ET.SubElement(element, item).text = name
    return _pretty(root, declaration=True)


def _dds_names(kind: str, name: str) -> tuple[list[str], list[str]]:
    """(publish, subscribe) DDS topics of one ROS permission, mangled as sros2's permissions.xsl does."""
    if kind == "publish":
        return ["rt" + name], []
    if kind == "subscribe":
        return [], ["rt" + name]
    if kind == "request":
        return ["rq" + name + "Request"], ["rr" + name + "Reply"]
    if kind == "reply":
        return ["rr" + name + "Reply"], ["rq" + name + "Request"]
    services = [f"{name}/_action/{s}" for s in ("cancel_goal", "get_result", "send_goal")]
    requests = ["rq" + s + "Request" for s in services]
    replies = ["rr" + s + "Reply" for s in services]
    topics = ["rt" + name + "/_action/feedback", "rt" + name + "/_action/status"]
    if kind == "call":
        return requests, replies + topics
    if kind == "execute":
        return replies + topics, requests
    raise ValueError(f"permission kind {kind!r}: not one of publish, subscribe, request, reply, call, execute")


def dds_topics(graph: NodeGraph) -> tuple[list[str], list[str]]:
    """(publish, subscribe) DDS topic names one enclave's permissions allow, in sros2's order, no repeats.

    sros2's permissions.xsl emits one topic group per policy element and mode, sorts the groups by
    their first topic and drops a topic equal to an earlier one; this does the same.
    """
    pub_groups: list[list[str]] = []
    sub_groups: list[list[str]] = []
    for prof in enclave_profiles(graph):
        for _, _, modes in _KINDS:
            for mode in modes:
                names = prof.resolved(mode)
                if not names:
                    continue
                pairs = [_dds_names(mode, n) for n in names]  # per name, as the xsl's for-each
                pub = [x for p, _ in pairs for x in p]
                sub = [x for _, s in pairs for x in s]
                pub_groups += [pub] if pub else []
                sub_groups += [sub] if sub else []

    def merged(groups: list[list[str]]) -> list[str]:
        out: list[str] = []
        for group in sorted(groups, key=lambda g: g[0]):  # stable, like xsl:sort
            out += [x for x in group if x not in out]
        return out
    return merged(pub_groups), merged(sub_groups)


def permissions_xml(graph: NodeGraph, domain_id: int, not_before: datetime.datetime,
                    not_after: datetime.datetime) -> str:
    """One enclave's permissions.xml, as `ros2 security create_permission` writes it for rmw_fastrtps_cpp."""
    root = ET.Element("dds", {"xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
                              "xsi:noNamespaceSchemaLocation":
                                  "http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd"})
    grant = ET.SubElement(ET.SubElement(root, "permissions"), "grant", name=graph.enclave)
    ET.SubElement(grant, "subject_name").text = f"CN={graph.enclave}"
    validity = ET.SubElement(grant, "validity")
    ET.SubElement(validity, "not_before").text = not_before.replace(tzinfo=None).isoformat()
    ET.SubElement(validity, "not_after").text = not_after.replace(tzinfo=None).isoformat()
    publish, subscribe = dds_topics(graph)
    _allow_rule(grant, domain_id, publish, subscribe)
    _allow_rule(grant, domain_id, [ROS_DISCOVERY_TOPIC], [ROS_DISCOVERY_TOPIC])
    ET.SubElement(grant, "default").text = "DENY"
    return _pretty(root)


def _allow_rule(grant: ET.Element, domain_id: int, publish: list[str], subscribe: list[str]) -> None:
    rule = ET.SubElement(grant, "allow_rule")
    ET.SubElement(ET.SubElement(rule, "domains"), "id").text = str(domain_id)
    for tag, names in (("publish", publish), ("subscribe", subscribe)):
        if names:
            topics = ET.SubElement(ET.SubElement(rule, tag), "topics")
            for name in names:
                ET.SubElement(topics, "topic").text = name


def governance_xml(domain_id: int) -> str:
    """sros2's default governance: authenticated participants only, access control on, everything encrypted."""
    root = ET.Element("dds", {"xmlns:xsi": "http://www.w3.org/2001/XMLSchema-instance",
                              "xsi:noNamespaceSchemaLocation":
                                  "http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd"})
    rule = ET.SubElement(ET.SubElement(root, "domain_access_rules"), "domain_rule")
    ET.SubElement(ET.SubElement(rule, "domains"), "id").text = str(domain_id)
    for tag, value in (("allow_unauthenticated_participants", "false"), ("enable_join_access_control", "true"),
                       ("discovery_protection_kind", "ENCRYPT"), ("liveliness_protection_kind", "ENCRYPT"),
                       ("rtps_protection_kind", "SIGN")):
        ET.SubElement(rule, tag).text = value
    topic_rule = ET.SubElement(ET.SubElement(rule, "topic_access_rules"), "topic_rule")
    for tag, value in (("topic_expression", "*"), ("enable_discovery_protection", "true"),
                       ("enable_liveliness_protection", "true"), ("enable_read_access_control", "true"),
                       ("enable_write_access_control", "true"), ("metadata_protection_kind", "ENCRYPT"),
                       ("data_protection_kind", "ENCRYPT")):
        ET.SubElement(topic_rule, tag).text = value
    return _pretty(root)


def _pretty(root: ET.Element, declaration: bool = False) -> str:
    ET.indent(root, space="  ")
    text = ET.tostring(root, encoding="unicode") + "\n"
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + text) if declaration else text


# -- keys, certificates, signatures (cryptography) ------------------------------------------------
def _new_key_and_cert(subject: str, ca_key=None, issuer=None):
    """A prime256v1 key and its certificate: self-signed CA (path length 1) or issued by the CA."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)])
    now = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
    is_ca = ca_key is None
    cert = (x509.CertificateBuilder().issuer_name(issuer.subject if issuer is not None else name)
            .subject_name(name).serial_number(x509.random_serial_number()).public_key(key.public_key())
            # a day early, as sros2 does (clock skew; Connext once read the validity as future)
            .not_valid_before(now - datetime.timedelta(days=1))
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=is_ca, path_length=1 if is_ca else None), critical=is_ca)
            .sign(key if is_ca else ca_key, hashes.SHA256()))
    return key, cert


def _write_key(key, path: Path) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(cert, path: Path) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _load_cert(path: Path):
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as e:
        raise KeystoreError(f"certificate {path}: {e}") from e


def _load_key(path: Path):
    from cryptography.hazmat.primitives import serialization

    try:
        return serialization.load_pem_private_key(path.read_bytes(), None)
    except (OSError, ValueError, TypeError) as e:
        raise KeystoreError(f"private key {path}: {e}") from e


def sign(content: bytes, cert, key) -> bytes:
    """S/MIME detached, text-mode PKCS#7 signature of `content` (what sros2 writes as .p7s)."""
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.serialization import pkcs7

    builder = pkcs7.PKCS7SignatureBuilder().set_data(content).add_signer(cert, key, hashes.SHA256())
    return builder.sign(serialization.Encoding.SMIME,
                        [pkcs7.PKCS7Options.Text, pkcs7.PKCS7Options.DetachedSignature])


def _symlink(target: str, link: Path) -> None:
    """A relative symlink, replaced if it points elsewhere (sros2's create_symlink)."""
    if link.is_symlink() and os.readlink(link) == target:
        return
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(target, link)


# -- the keystore ------------------------------------------------------------------------------------
@dataclass
class Keystore:
    """An sros2-layout keystore folder."""

    root: Path

    @property
    def enclaves_dir(self) -> Path:
        return self.root / "enclaves"

    def enclave_dir(self, enclave: str) -> Path:
        """The folder of one enclave (`/ct/scanner` -> enclaves/ct/scanner)."""
        return self.enclaves_dir / enclave.strip("/")

    def is_valid(self) -> bool:
        """The files sros2's is_valid_keystore requires exist."""
        return all((self.root / p).is_file() for p in (
            "public/permissions_ca.cert.pem", "public/identity_ca.cert.pem", "private/permissions_ca.key.pem",
            "private/identity_ca.key.pem", "enclaves/governance.p7s"))

    def enclaves(self) -> list[str]:
        """Enclave names present (every folder holding a key.pem), as sros2's list_enclaves."""
        return sorted("/" + p.parent.relative_to(self.enclaves_dir).as_posix()
                      for p in self.enclaves_dir.glob("**/key.pem"))

    def create(self, domain_id: int) -> None:
        """CA, symlinks, signed governance (kept if present, as sros2 create_keystore)."""
        if self.root.exists() and not self.root.is_dir():
            raise KeystoreError(f"keystore {self.root}: is a file, not a folder")
        if self.root.exists() and not self.is_valid() and any(self.root.iterdir()):
            raise KeystoreError(f"keystore {self.root}: exists, is not empty and is not a keystore "
                                "(no public/identity_ca.cert.pem ... enclaves/governance.p7s); choose another folder")
        for sub in ("public", "private", "enclaves"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        os.chmod(self.root / "private", 0o700)
        if not all((self.root / p).is_file() for p in ("public/ca.cert.pem", "private/ca.key.pem")):
            key, cert = _new_key_and_cert(CA_COMMON_NAME)
            _write_key(key, self.root / "private/ca.key.pem")
            _write_cert(cert, self.root / "public/ca.cert.pem")
        for name in ("identity_ca", "permissions_ca"):
            _symlink("ca.cert.pem", self.root / f"public/{name}.cert.pem")
            _symlink("ca.key.pem", self.root / f"private/{name}.key.pem")
        governance = self.enclaves_dir / "governance.xml"
        if not governance.is_file():
            governance.write_text(governance_xml(domain_id))
        signed = self.enclaves_dir / "governance.p7s"
        if not signed.is_file():
            signed.write_bytes(self._sign(governance.read_bytes()))

    def _sign(self, content: bytes) -> bytes:
        return sign(content, _load_cert(self.root / "public/permissions_ca.cert.pem"),
                    _load_key(self.root / "private/permissions_ca.key.pem"))

    def create_enclave(self, graph: NodeGraph, domain_id: int) -> Path:
        """The enclave's key and certificate (kept if present) and its permissions from `graph` (rewritten)."""
        if not self.is_valid():
            raise KeystoreError(f"keystore {self.root}: not a keystore (create it first)")
        validate_enclave(graph.enclave)
        folder = self.enclave_dir(graph.enclave)
        folder.mkdir(parents=True, exist_ok=True)
        for name in ("identity_ca.cert.pem", "permissions_ca.cert.pem"):
            _symlink(os.path.relpath(self.root / "public" / name, folder), folder / name)
        _symlink(os.path.relpath(self.enclaves_dir / "governance.p7s", folder), folder / "governance.p7s")
        cert_path, key_path = folder / "cert.pem", folder / "key.pem"
        if not (cert_path.is_file() and key_path.is_file()):
            for stale in (cert_path, key_path):
                stale.unlink(missing_ok=True)
            key, cert = _new_key_and_cert(graph.enclave, _load_key(self.root / "private/identity_ca.key.pem"),
                                          _load_cert(self.root / "public/identity_ca.cert.pem"))
            _write_key(key, key_path)
            _write_cert(cert, cert_path)
        cert = _load_cert(cert_path)
        text = permissions_xml(graph, domain_id, cert.not_valid_before_utc, cert.not_valid_after_utc)
        (folder / "permissions.xml").write_text(text)
        (folder / "permissions.p7s").write_bytes(self._sign(text.encode()))
        return folder


def validate_enclave(name: str) -> None:
    """An enclave name is an absolute ROS namespace (sros2 checks it with validate_namespace)."""
    parts = name.split("/")
    if not name.startswith("/") or name == "/" or any(not p or not (p[0].isalpha() or p[0] == "_") or
                                                      not all(c.isalnum() or c == "_" for c in p)
                                                      for p in parts[1:]):
        raise KeystoreError(f"enclave {name!r}: must be an absolute ROS namespace such as /ct/scanner")


def create_keystore(root: Path, graphs: list[NodeGraph] | None = None, domain_id: int | None = None) -> Keystore:
    """A keystore at `root` with one enclave per graph entry (default: the suite's nodes and client)."""
    domain = default_domain() if domain_id is None else domain_id
    if not 0 <= domain <= 232:
        raise KeystoreError(f"domain id {domain}: must be 0..232")
    store = Keystore(Path(root))
    store.create(domain)
    for graph in graphs if graphs is not None else suite_graph():
        store.create_enclave(graph, domain)
    return store


def security_environment(keystore: Path) -> dict[str, str]:
    """The ROS_SECURITY_* variables that make rcl enforce a keystore (each node picks its enclave)."""
    store = Keystore(Path(keystore))
    if not store.is_valid():
        raise KeystoreError(f"keystore {keystore}: not a keystore (make one with `ct-keystore create {keystore}`)")
    return {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
            KEYSTORE_ENV: str(store.root.resolve())}


def default_domain() -> int:
    """ROS_DOMAIN_ID, else 0 (as sros2)."""
    text = os.environ.get(DEFAULT_DOMAIN_ENV, "") or "0"
    try:
        return int(text)
    except ValueError:
        raise KeystoreError(f"{DEFAULT_DOMAIN_ENV}={text!r}: not an integer") from None


# -- checks --------------------------------------------------------------------------------------------
_MESSAGE_DIGEST_OID = bytes.fromhex("06092a864886f70d010904")  # pkcs-9 messageDigest, DER


def _tlv(buf: bytes, i: int) -> tuple[int, int, int]:
    """(tag, value start, value end) of the DER element at i."""
    tag, n = buf[i], buf[i + 1]
    i += 2
    if n & 0x80:
        k = n & 0x7F
        n = int.from_bytes(buf[i:i + k], "big")
        i += k
    if i + n > len(buf):
        raise ValueError("truncated DER")
    return tag, i, i + n


def _children(buf: bytes, start: int, end: int) -> list[tuple[int, int, int, int]]:
    """(tag, element start, value start, value end) of each DER element in buf[start:end]."""
    out, i = [], start
    while i < end:
        tag, s, e = _tlv(buf, i)
        out.append((tag, i, s, e))
        i = e
    return out


def verify_signed(p7s: Path, ca_cert: Path, content: bytes) -> None:
    """Check that the S/MIME .p7s is the CA's signature of exactly `content` (text mode, as sros2 signs).

    The PKCS#7 SignedData is read here (cryptography has no PKCS#7 verify): the signer's
    messageDigest attribute must be the SHA-256 of the canonical text (a text/plain header, CRLF
    line ends) and the signed attributes must carry the CA key's ECDSA/SHA-256 signature.
    """
    import email
    import hashlib

    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    try:
        message = email.message_from_bytes(p7s.read_bytes())
        parts = message.get_payload() if message.is_multipart() else []
        der = next(p.get_payload(decode=True) for p in parts
                   if p.get_content_type() in ("application/x-pkcs7-signature", "application/pkcs7-signature"))
        _, s, e = _tlv(der, 0)  # ContentInfo
        explicit = _children(der, s, e)[1][2]  # inside [0] EXPLICIT: the SignedData
        _, s, e = _tlv(der, explicit)
        signer_infos = _children(der, s, e)[-1]
        _, s, e = _tlv(der, signer_infos[2])  # the first SignerInfo
        fields = _children(der, s, e)
        attrs = next(f for f in fields if f[0] == 0xA0)
        signature = next(f for f in fields if f[0] == 0x04)
        signed_attrs = b"\x31" + der[attrs[1] + 1:attrs[3]]  # signed as a SET, not as [0]
        digest = None
        for _, _, s, e in _children(der, attrs[2], attrs[3]):
            kids = _children(der, s, e)
            if der[kids[0][1]:kids[0][3]] == _MESSAGE_DIGEST_OID:
                _, _, vs, ve = _children(der, kids[1][2], kids[1][3])[0]
                digest = der[vs:ve]
    except (OSError, StopIteration, IndexError, ValueError, TypeError) as e:
        raise KeystoreError(f"signature {p7s}: not an S/MIME PKCS#7 signature ({type(e).__name__})") from e
    canonical = b"Content-Type: text/plain\r\n\r\n" + content.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n")
    if digest != hashlib.sha256(canonical).digest():
        raise KeystoreError(f"signature {p7s}: signs other content than {p7s.with_suffix('.xml').name}")
    try:
        _load_cert(ca_cert).public_key().verify(der[signature[2]:signature[3]], signed_attrs,
                                                ec.ECDSA(hashes.SHA256()))
    except (InvalidSignature, TypeError, AttributeError) as e:
        raise KeystoreError(f"signature {p7s}: not made by the CA {ca_cert} ({type(e).__name__})") from e


def check_keystore(root: Path, graphs: list[NodeGraph] | None = None) -> list[str]:
    """Every problem of a keystore: missing files, certificates not issued by its CA, signatures, stale permissions."""
    store = Keystore(Path(root))
    if not store.is_valid():
        return [f"keystore {root}: not a keystore (missing public/, private/ CA files or enclaves/governance.p7s)"]
    from cryptography.exceptions import InvalidSignature

    problems: list[str] = []
    ca = _load_cert(store.root / "public/identity_ca.cert.pem")
    ca_path = store.root / "public/permissions_ca.cert.pem"
    try:
        verify_signed(store.enclaves_dir / "governance.p7s", ca_path,
                      (store.enclaves_dir / "governance.xml").read_bytes())
    except (KeystoreError, OSError) as e:
        problems.append(str(e))
    for graph in graphs if graphs is not None else suite_graph():
        folder = store.enclave_dir(graph.enclave)
        missing = [n for n in ("cert.pem", "key.pem", "permissions.xml", "permissions.p7s", "governance.p7s",
                               "identity_ca.cert.pem", "permissions_ca.cert.pem") if not (folder / n).is_file()]
        if missing:
            problems.append(f"enclave {graph.enclave}: missing {', '.join(missing)}")
            continue
        cert = _load_cert(folder / "cert.pem")
        try:
            cert.verify_directly_issued_by(ca)
        except (InvalidSignature, ValueError, TypeError) as e:
            problems.append(f"enclave {graph.enclave}: cert.pem not issued by the keystore's CA ({type(e).__name__})")
        try:
            verify_signed(folder / "permissions.p7s", ca_path, (folder / "permissions.xml").read_bytes())
        except KeystoreError as e:
            problems.append(f"enclave {graph.enclave}: {e}")
        granted = granted_topics((folder / "permissions.xml").read_text())
        publish, subscribe = dds_topics(graph)
        want = {("publish", x) for x in publish + [ROS_DISCOVERY_TOPIC]} | \
               {("subscribe", x) for x in subscribe + [ROS_DISCOVERY_TOPIC]}
        if granted != want:
            extra = sorted(f"{k} {n}" for k, n in granted - want)
            lost = sorted(f"{k} {n}" for k, n in want - granted)
            problems.append(f"enclave {graph.enclave}: permissions differ from the graph (regenerate with "
                            f"ct-keystore create): extra {extra[:5]}, missing {lost[:5]}")
    return problems


def granted_topics(permissions: str) -> set[tuple[str, str]]:
    """(publish|subscribe, DDS topic) pairs a permissions.xml allows."""
    root = ET.fromstring(permissions)
    return {(kind.tag, topic.text or "") for rule in root.iter("allow_rule")
            for kind in rule if kind.tag in ("publish", "subscribe") for topic in kind.iter("topic")}


# -- the command -----------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """`ct-keystore`: create or check the suite's SROS2 keystore, or print its sros2 policy."""
    parser = argparse.ArgumentParser(prog="ct-keystore", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    create = sub.add_parser("create", help="create (or update) a keystore with one enclave per node")
    create.add_argument("keystore", type=Path)
    create.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain the governance and permissions allow (default: ROS_DOMAIN_ID, else 0)")
    check = sub.add_parser("check", help="verify certificates, signatures and permissions against the graph")
    check.add_argument("keystore", type=Path)
    policy = sub.add_parser("policy", help="write the graph as an sros2 policy.xml")
    policy.add_argument("-o", "--output", type=Path, help="file to write (default: standard output)")
    args = parser.parse_args(argv)
    try:
        if args.command == "create":
            store = create_keystore(args.keystore, domain_id=args.domain_id)
            for enclave in store.enclaves():
                print(f"enclave {enclave}: {store.enclave_dir(enclave)}")
            print(f"keystore {store.root}: ready; run nodes with ROS_SECURITY_KEYSTORE={store.root.resolve()} "
                  "ROS_SECURITY_ENABLE=true ROS_SECURITY_STRATEGY=Enforce ... --ros-args --enclave /ct/<node>")
            return 0
        if args.command == "check":
            problems = check_keystore(args.keystore)
            for p in problems:
                print(f"error: {p}", file=sys.stderr)
            if not problems:
                print(f"keystore {args.keystore}: every enclave's certificate, signature and permissions check out")
            return 2 if problems else 0
        text = policy_xml(suite_graph())
        if args.output is None:
            sys.stdout.write(text)
        else:
            if args.output.exists():
                raise KeystoreError(f"--output {args.output}: exists; not overwritten")
            args.output.write_text(text)
        return 0
    except (KeystoreError, OSError) as e:
        print(f"ct-keystore: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
