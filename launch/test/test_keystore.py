"""ct-keystore: sros2's keystore layout and formats, signatures that verify, permissions = the declared graph,
and what the PyPI RMW does under SROS2 Enforce (docs/security.md)."""
from __future__ import annotations

import datetime
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ct import keystore as ks

NB = datetime.datetime(2026, 12, 17, 2, 0, 0)
NA = datetime.datetime(2036, 12, 15, 2, 0, 0)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> ks.Keystore:
    return ks.create_keystore(tmp_path_factory.mktemp("ks") / "keystore", domain_id=42)


def _tree(root: Path) -> dict[str, str]:
    """path -> 'file' or '-> target' for every entry under root."""
    return {p.relative_to(root).as_posix(): (f"-> {os.readlink(p)}" if p.is_symlink() else
                                            "dir" if p.is_dir() else "file") for p in sorted(root.rglob("*"))}


def test_the_keystore_has_sros2s_layout_and_one_enclave_per_node(store) -> None:
    tree = _tree(store.root)
    assert {k: v for k, v in tree.items() if not k.startswith("enclaves/ct/")} == {
        "enclaves": "dir", "enclaves/ct": "dir",
        "enclaves/governance.p7s": "file", "enclaves/governance.xml": "file",
        "private": "dir", "private/ca.key.pem": "file",
        "private/identity_ca.key.pem": "-> ca.key.pem", "private/permissions_ca.key.pem": "-> ca.key.pem",
        "public": "dir", "public/ca.cert.pem": "file",
        "public/identity_ca.cert.pem": "-> ca.cert.pem", "public/permissions_ca.cert.pem": "-> ca.cert.pem"}
    assert store.enclaves() == sorted(["/ct/turntable", "/ct/camera", "/ct/scanner", "/ct/reconstructor",
                                       "/ct/interpolator", "/ct/contact_replay", "/ct/client"])
    for enclave in store.enclaves():
        name = enclave.strip("/")
        assert {k[len(f"enclaves/{name}/"):]: v for k, v in tree.items() if k.startswith(f"enclaves/{name}/")} == {
            "cert.pem": "file", "key.pem": "file", "permissions.xml": "file", "permissions.p7s": "file",
            "governance.p7s": "-> ../../governance.p7s",
            "identity_ca.cert.pem": "-> ../../../public/identity_ca.cert.pem",
            "permissions_ca.cert.pem": "-> ../../../public/permissions_ca.cert.pem"}
        key_mode = (store.enclave_dir(enclave) / "key.pem").stat().st_mode
        assert key_mode & 0o077 == 0, "a private key is readable by others"
    assert (store.root / "private/ca.key.pem").stat().st_mode & 0o077 == 0


def test_certificates_chain_to_the_ca_and_every_signature_verifies(store) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    ca = x509.load_pem_x509_certificate((store.root / "public/ca.cert.pem").read_bytes())
    assert ca.subject.rfc4514_string() == "CN=sros2CA"
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert ks.check_keystore(store.root) == []
    for enclave in store.enclaves():
        folder = store.enclave_dir(enclave)
        cert = x509.load_pem_x509_certificate((folder / "cert.pem").read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.rfc4514_string() == f"CN={enclave}"
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey) and cert.public_key().curve.name == "secp256r1"
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        ks.verify_signed(folder / "permissions.p7s", store.root / "public/permissions_ca.cert.pem",
                         (folder / "permissions.xml").read_bytes())
    governance = (store.enclaves_dir / "governance.xml").read_bytes()
    ks.verify_signed(store.enclaves_dir / "governance.p7s", store.root / "public/ca.cert.pem", governance)
    assert b"<allow_unauthenticated_participants>false</allow_unauthenticated_participants>" in governance
    assert b"<id>42</id>" in governance
    with pytest.raises(ks.KeystoreError, match="signs other content"):
        ks.verify_signed(store.enclaves_dir / "governance.p7s", store.root / "public/ca.cert.pem",
                         governance.replace(b"false", b"true"))


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_openssl_accepts_every_signature_as_fast_dds_would(store) -> None:
    """OpenSSL's S/MIME verify (what Fast DDS's PKI plugins call) against the CA, content extracted."""
    files = [store.enclaves_dir / "governance.p7s"] + [store.enclave_dir(e) / "permissions.p7s"
                                                       for e in store.enclaves()]
    for p7s in files:
        proc = subprocess.run(["openssl", "smime", "-verify", "-in", str(p7s), "-CAfile",
                               str(store.root / "public/permissions_ca.cert.pem"), "-text"], capture_output=True)
        assert proc.returncode == 0, proc.stderr.decode()
        assert proc.stdout.replace(b"\r\n", b"\n") == p7s.with_suffix(".xml").read_bytes()


def test_check_finds_a_tampered_permissions_file_and_a_foreign_certificate(store, tmp_path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(store.root, copy, symlinks=True)
    scanner = ks.Keystore(copy).enclave_dir("/ct/scanner")
    text = (scanner / "permissions.xml").read_text()
    (scanner / "permissions.xml").write_text(text.replace("<default>DENY</default>", "<default>ALLOW</default>"))
    other = ks.create_keystore(tmp_path / "other", ks.suite_graph()[:2], domain_id=42)
    shutil.copy(other.enclave_dir("/ct/turntable") / "cert.pem", ks.Keystore(copy).enclave_dir("/ct/turntable"))
    for name in ("permissions.xml", "permissions.p7s"):  # validly signed, by another CA
        shutil.copy(other.enclave_dir("/ct/camera") / name, ks.Keystore(copy).enclave_dir("/ct/camera"))
    problems = ks.check_keystore(copy)
    assert any(re.search(r"/ct/scanner: signature .*permissions.p7s: signs other content", p) for p in problems), \
        problems
    assert any("/ct/turntable: cert.pem not issued by the keystore's CA" in p for p in problems), problems
    assert any(re.search(r"/ct/camera: signature .*: not made by the CA", p) for p in problems), problems
    assert len(problems) == 3, problems
    assert ks.main(["check", str(copy)]) == 2


def test_permissions_grant_exactly_the_declared_graph(store) -> None:
    def granted(enclave: str) -> set[tuple[str, str]]:
        return ks.granted_topics((store.enclave_dir(enclave) / "permissions.xml").read_text())

    turntable = granted("/ct/turntable")
    assert ("publish", "rt/turntable/joint_states") in turntable
    assert ("subscribe", "rq/turntable/rotate/_action/send_goalRequest") in turntable  # serves Rotate
    assert ("publish", "rr/turntable/rotate/_action/send_goalReply") in turntable
    assert ("publish", "rr/turntable/set_parametersReply") in turntable
    assert not any("camera" in t for _, t in turntable)
    scanner = granted("/ct/scanner")
    assert ("publish", "rq/turntable/rotate/_action/send_goalRequest") in scanner  # calls Rotate
    assert ("publish", "rq/turntable/rotate/_action/cancel_goalRequest") in scanner
    assert ("subscribe", "rt/camera/camera/color/image_raw") in scanner
    assert ("publish", "rt/camera/camera/color/image_raw") not in scanner  # it cannot pose as the camera
    assert ("subscribe", "rq/scanner/scan/_action/send_goalRequest") in scanner
    client = granted("/ct/client")
    assert ("publish", "rq/scanner/scan/_action/send_goalRequest") in client
    assert ("publish", "rq/interpolator/get_contact_frameRequest") in client
    assert ("publish", "rq/interpolator/get_parametersRequest") in client
    assert ("publish", "rq/interpolator/set_parametersRequest") not in client  # parameters stay as launched
    assert ("publish", "rq/turntable/rotate/_action/send_goalRequest") in client  # a Rotate from tools
    assert ("subscribe", "rt/contact_frames") in client and ("publish", "rt/contact_frames") not in client
    # Nobody may set another node's parameters: only a node itself answers its set_parameters.
    for enclave in store.enclaves():
        assert not any(k == "publish" and t.endswith("/set_parametersRequest") for k, t in granted(enclave))
    # Each grant is exactly the mangled graph plus ros_discovery_info, and nothing else.
    for graph in ks.suite_graph():
        publish, subscribe = ks.dds_topics(graph)
        assert granted(graph.enclave) == {("publish", t) for t in publish + ["ros_discovery_info"]} | \
            {("subscribe", t) for t in subscribe + ["ros_discovery_info"]}
        xml = (store.enclave_dir(graph.enclave) / "permissions.xml").read_text()
        assert f"<subject_name>CN={graph.enclave}</subject_name>" in xml and "<default>DENY</default>" in xml
        assert xml.count("<id>42</id>") == 2


# sros2 0.13 (Jazzy) `create_permission` output for this graph, made with its permissions.xsl and lxml
# (rmw_fastrtps_cpp, domain 7): ct-keystore must write the same bytes.
SROS2_PERMISSIONS = """\
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="/ct/t">
      <subject_name>CN=/ct/t</subject_name>
      <validity>
        <not_before>2026-12-17T02:00:00</not_before>
        <not_after>2036-12-15T02:00:00</not_after>
      </validity>
      <allow_rule>
        <domains>
          <id>7</id>
        </domains>
        <publish>
          <topics>
            <topic>rq/a/srvRequest</topic>
            <topic>rr/t/act/_action/cancel_goalReply</topic>
            <topic>rr/t/act/_action/get_resultReply</topic>
            <topic>rr/t/act/_action/send_goalReply</topic>
            <topic>rt/t/act/_action/feedback</topic>
            <topic>rt/t/act/_action/status</topic>
            <topic>rt/x</topic>
          </topics>
        </publish>
        <subscribe>
          <topics>
            <topic>rq/t/act/_action/cancel_goalRequest</topic>
            <topic>rq/t/act/_action/get_resultRequest</topic>
            <topic>rq/t/act/_action/send_goalRequest</topic>
            <topic>rr/a/srvReply</topic>
          </topics>
        </subscribe>
      </allow_rule>
      <allow_rule>
        <domains>
          <id>7</id>
        </domains>
        <publish>
          <topics>
            <topic>ros_discovery_info</topic>
          </topics>
        </publish>
        <subscribe>
          <topics>
            <topic>ros_discovery_info</topic>
          </topics>
        </subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
"""


def test_permissions_xml_is_byte_for_byte_what_sros2_writes() -> None:
    graph = ks.NodeGraph("t", "/ct/t", publish=("x",), request=("/a/srv",), execute=("~/act",), standard=False)
    assert ks.permissions_xml(graph, 7, NB, NA) == SROS2_PERMISSIONS


def test_policy_is_sros2s_format_with_every_enclave() -> None:
    import xml.etree.ElementTree as ET

    root = ET.fromstring(ks.policy_xml(ks.suite_graph()))
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    paths = [e.get("path") for e in root.iter("enclave")]
    assert paths == sorted(set(ks.NODE_ENCLAVES.values()) | {ks.CLIENT_ENCLAVE})
    scanner = root.find("enclaves/enclave[@path='/ct/scanner']/profiles/profile")
    assert scanner.get("node") == "scanner" and scanner.get("ns") == "/"
    assert [a.text for a in scanner.find("actions[@call='ALLOW']")] == ["/turntable/rotate"]
    assert [a.text for a in scanner.find("actions[@execute='ALLOW']")] == ["/scanner/scan"]


def test_rerun_keeps_keys_and_refuses_a_folder_that_is_not_a_keystore(tmp_path, capsys) -> None:
    root = tmp_path / "ks"
    assert ks.main(["create", str(root), "--domain-id", "3"]) == 0
    key = (root / "enclaves/ct/scanner/key.pem").read_bytes()
    ca = (root / "private/ca.key.pem").read_bytes()
    assert ks.main(["create", str(root), "--domain-id", "3"]) == 0
    assert (root / "enclaves/ct/scanner/key.pem").read_bytes() == key
    assert (root / "private/ca.key.pem").read_bytes() == ca
    data = tmp_path / "recordings"
    data.mkdir()
    (data / "scan.mcap").write_bytes(b"precious")
    capsys.readouterr()
    assert ks.main(["create", str(data)]) == 2
    assert "is not a keystore" in capsys.readouterr().err
    assert sorted(p.name for p in data.iterdir()) == ["scan.mcap"]
    out = tmp_path / "policy.xml"
    out.write_text("mine")
    assert ks.main(["policy", "-o", str(out)]) == 2 and out.read_text() == "mine"
    assert ks.main(["create", str(tmp_path / "k2"), "--domain-id", "300"]) == 2
    with pytest.raises(ks.KeystoreError, match="absolute ROS namespace"):
        ks.validate_enclave("ct/scanner")


# -- against the nodes ---------------------------------------------------------------------------
def _node_graph(ros, name: str) -> dict[str, set[str]]:
    n = ros.node
    pubs = {t for t, _ in n.get_publisher_names_and_types_by_node(name, "/")}
    subs = {t for t, _ in n.get_subscriber_names_and_types_by_node(name, "/")}
    srvs = {s for s, _ in n.get_service_names_and_types_by_node(name, "/")}
    clis = {s for s, _ in n.get_client_names_and_types_by_node(name, "/")}
    return {"publish": pubs, "subscribe": subs, "reply": srvs, "request": clis}


def _declared(graph: ks.NodeGraph) -> dict[str, set[str]]:
    """What rcl shows for a declared graph: actions as their hidden services and topics."""
    out = {k: set(graph.resolved(k)) for k in ("publish", "subscribe", "reply", "request")}
    for action in graph.resolved("execute"):
        out["reply"] |= {f"{action}/_action/{s}" for s in ("cancel_goal", "get_result", "send_goal")}
        out["publish"] |= {f"{action}/_action/feedback", f"{action}/_action/status"}
    for action in graph.resolved("call"):
        out["request"] |= {f"{action}/_action/{s}" for s in ("cancel_goal", "get_result", "send_goal")}
        out["subscribe"] |= {f"{action}/_action/feedback", f"{action}/_action/status"}
    return out


@pytest.mark.ros
@pytest.mark.slow
def test_the_declared_graph_is_what_the_running_nodes_declare(ros, processes) -> None:
    """Start the nodes (sim) and compare rcl's view of each with suite_graph(): a drift fails here."""
    argv = {
        "turntable": [sys.executable, "-m", "ct_capture.turntable_node", "--ros-args", "-p", "sim:=true"],
        "camera": [sys.executable, "-m", "ct_capture.camera_node", "--ros-args", "-p", "backend:=sim",
                   "-p", "width:=64", "-p", "height:=48", "-p", "fps:=2", "-p", "publish_pointcloud:=true"],
        "scanner": [sys.executable, "-m", "ct_capture.scan_node", "--ros-args", "-p", "record_pointcloud:=true"],
        "reconstructor": [sys.executable, "-m", "ct_reconstruct.node"],
        "interpolator": [sys.executable, "-m", "ct_interpolate.node"],
    }
    procs = {name: processes.start(args, name=name) for name, args in argv.items()}
    graphs = {g.node: g for g in ks.suite_graph()}
    deadline = time.monotonic() + 90.0
    seen: dict[str, dict[str, set[str]]] = {}
    while time.monotonic() < deadline:
        for name, proc in procs.items():
            assert proc.poll() is None, f"{name} exited:\n{processes.output(proc)}"
        seen = {name: _node_graph(ros, name) for name in argv
                if name in {n for n, _ in ros.node.get_node_names_and_namespaces()}}
        if len(seen) == len(argv) and all(seen[n] == _declared(graphs[n]) for n in argv):
            break
        time.sleep(0.5)
    for name in argv:
        got, want = seen.get(name, {}), _declared(graphs[name])
        drift = {k: {"undeclared": sorted(got.get(k, set()) - want[k]), "not seen": sorted(want[k] - got.get(k, set()))}
                 for k in want if got.get(k) != want[k]}
        assert not drift, f"{name}: suite_graph() differs from the running node: {drift}"


@pytest.mark.ros
@pytest.mark.slow
def test_under_enforce_a_node_never_runs_unprotected(ros, processes, tmp_path, ros_isolation) -> None:
    """Enforce without the node's enclave: rcl refuses; with it, this RMW refuses too (Fast DDS built without
    security, docs/security.md); either way a participant without credentials never sees the node."""
    store = ks.create_keystore(tmp_path / "ks", [g for g in ks.suite_graph() if g.node == "turntable"],
                               domain_id=ros_isolation)
    env = dict(os.environ, **ks.security_environment(store.root))
    base = [sys.executable, "-m", "ct_capture.turntable_node", "--ros-args", "-p", "sim:=true", "--enclave"]
    missing = processes.start(base + ["/ct/nobody"], name="no_enclave", env=env)
    enclaved = processes.start(base + ["/ct/turntable"], name="enclaved", env=env)
    for proc in (missing, enclaved):
        try:
            proc.wait(60.0)
        except subprocess.TimeoutExpired:
            pass
    time.sleep(1.0)  # discovery time for anything that did come up
    assert "turntable" not in {n for n, _ in ros.node.get_node_names_and_namespaces()}
    assert ros.node.count_publishers("/turntable/joint_states") == 0
    assert missing.poll() not in (None, 0), processes.output(missing)
    assert re.search(r"SECURITY ERROR: directory '.*enclaves/ct/nobody' does not exist", processes.output(missing))
    out = processes.output(enclaved)
    assert enclaved.poll() not in (None, 0) and "This Fast DDS version doesn't have the security libraries" in out, (
        "the enclaved node did not refuse: if the RMW now loads DDS security, add the peer test of "
        "docs/security.md\n" + out)
