"""ct-scan-rig and SROS2: every node gets its enclave, `--keystore` runs the rig enforced (docs/security.md)."""
from __future__ import annotations

import sys

import pytest

from ct import keystore as ks
from ct import run, steps
from ct.paths import config_file


def test_every_node_gets_its_own_enclave(tmp_path) -> None:
    commands = run.node_commands(config_file("scan.yaml"), True, None, None, str(tmp_path))
    for name, argv in commands.items():
        ros_args = argv[argv.index("--ros-args"):]
        assert ros_args[ros_args.index("--enclave") + 1] == ks.NODE_ENCLAVES[name] == f"/ct/{name}"
    assert set(commands) <= set(ks.NODE_ENCLAVES)
    # ct-demo's other nodes too
    for name, argv in (("interpolator", steps.interpolator_argv(tmp_path)),
                       ("reconstructor", steps.reconstructor_argv(tmp_path))):
        assert argv[argv.index("--enclave") + 1] == ks.NODE_ENCLAVES[name], argv


def test_a_keystore_that_is_not_one_is_refused(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        run.scan_rig(["--sim", "--keystore", str(tmp_path)])
    assert exc.value.code == 2
    assert "--keystore: keystore" in capsys.readouterr().err


@pytest.mark.ros
@pytest.mark.slow
def test_keystore_runs_the_rig_enforced(tmp_path, processes, ros_isolation) -> None:
    """The nodes find their enclaves under Enforce; this RMW then refuses to start them, so the rig stops."""
    store = ks.create_keystore(tmp_path / "ks", domain_id=ros_isolation)
    proc = processes.start([sys.executable, "-m", "ct.run", "--sim", "--keystore", str(store.root),
                            "--output-dir", str(tmp_path / "scans")], name="ct-scan-rig")
    assert proc.wait(90.0) == 1
    out = processes.output(proc)
    assert f"Found security directory: {store.root.resolve()}/enclaves/ct/turntable" in out, out
    assert "This Fast DDS version doesn't have the security libraries" in out, out
    assert "exited with code 1: stopping the rig" in out, out
    assert not list((tmp_path / "scans").glob("**/*.mcap")), "an enforced rig recorded without security"
