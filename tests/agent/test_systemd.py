"""The systemd unit passes `systemd-analyze verify`; install-service stages a working tree."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "configs" / "systemd" / "companion@.service"


def test_unit_declares_the_promised_behaviour():
    text = UNIT.read_text()
    for line in ("Type=notify", "Restart=on-failure", "WatchdogSec=", "StandardOutput=journal",
                 "KillSignal=SIGTERM", "NoNewPrivileges=yes", "ProtectSystem=strict"):
        assert line in text


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify(tmp_path):
    # verify checks that ExecStart exists: point it at this checkout's companion script.
    exe = Path(sys.executable).with_name("companion")
    if not exe.exists():
        pytest.skip(f"{exe} is not installed (pip install -e .)")
    unit = tmp_path / "companion@M1.service"
    unit.write_text(UNIT.read_text().replace("/opt/companion/.venv/bin/companion", str(exe)))
    proc = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "companion@M1.service" not in proc.stderr, proc.stderr  # no warnings about our unit


def test_install_service_stages_configs_that_still_resolve(tmp_path):
    proc = subprocess.run([str(REPO / "scripts" / "install-service"), "--root", str(tmp_path),
                           str(REPO / "configs" / "drones" / "virtual-4.yaml")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    staged = tmp_path / "etc" / "companion" / "drones" / "virtual-4.yaml"
    assert (tmp_path / "etc" / "systemd" / "system" / "companion@.service").is_file()
    from companion.config import load_drone_config

    cfg = load_drone_config(staged)
    assert cfg.scenario_path.resolve().is_relative_to((tmp_path / "etc" / "companion").resolve())


def test_install_service_refuses_a_config_outside_configs_drones(tmp_path):
    other = tmp_path / "x.yaml"
    other.write_text("agent: {}\n")
    proc = subprocess.run([str(REPO / "scripts" / "install-service"), "--root", str(tmp_path), str(other)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "configs/drones" in proc.stderr
