"""One real PX4 SITL instance (SIH quadrotor) for a test: lock-probed instance number, own
working directory, own process group, ended by its id.

The PX4 folder is the user's build (``build/px4_sitl_default`` layout: ``bin/px4`` and
``etc/``), named by COMPANION_PX4_DIR. Instance N has MAVLink system id N + 1. Its API link
listens on UDP 14580 + N; it sends to 14540 + N only for N <= 9 (PX4's px4-rc.mavlink sends
every instance above 9 to 14549), so a client talks to it as ``udpout://127.0.0.1:14580+N``:
PX4 answers whoever spoke to it first. Its GCS link listens on 18570 + N.
"""

from __future__ import annotations

import errno
import fcntl
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

PX4_LOCK_DIR = Path("/tmp")        # PX4 posix main.cpp: LOCK_FILE_PATH "/tmp/px4_lock" + "-N"
SIH_HOME = (47.397742, 8.545594)   # SIH_LOC_LAT0 / SIH_LOC_LON0 defaults: where every instance starts


def instance_is_free(n: int, lock_dir: Path = PX4_LOCK_DIR) -> bool:
    """Whether no PX4 holds instance ``n``: probe its lock file as PX4 takes it (flock
    LOCK_EX | LOCK_NB), and let go at once so that PX4 can take it."""
    path = lock_dir / f"px4_lock-{n}"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return False
        raise
    finally:
        os.close(fd)          # closing drops the lock
    return True


def free_instance(instances: range, lock_dir: Path = PX4_LOCK_DIR) -> int:
    for n in instances:
        if instance_is_free(n, lock_dir):
            return n
    raise RuntimeError(f"every PX4 instance in {instances.start}..{instances.stop - 1} is taken "
                       f"(lock files {lock_dir}/px4_lock-N)")


def command_path(px4_dir: Path, work: Path) -> str:
    """PATH for PX4's startup script. A build has ``bin/px4-<module>`` as symlinks to px4; a
    copy that flattened them into plain files cannot run them, so links are made afresh in
    the working directory (the shell goes on to the next PATH entry after a file it may not run)."""
    path = os.environ.get("PATH", "")
    probe = px4_dir / "bin" / "px4-param"
    if probe.exists() and not os.access(probe, os.X_OK):
        links = work / "px4-commands"
        links.mkdir(exist_ok=True)
        for f in (px4_dir / "bin").iterdir():
            if f.name.startswith("px4-") and f.name != "px4-alias.sh" and not (links / f.name).exists():
                (links / f.name).symlink_to(px4_dir / "bin" / "px4")
        path = f"{links}:{path}"
    return path


@dataclass
class Px4Sitl:
    px4_dir: Path
    instance: int
    work: Path
    home: tuple[float, float] = SIH_HOME
    proc: subprocess.Popen | None = None

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_url(self) -> str:
        return f"udpout://127.0.0.1:{14580 + self.instance}"

    @property
    def gcs_port(self) -> int:
        return 18570 + self.instance

    def start(self) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim",
                   PX4_HOME_LAT=repr(self.home[0]), PX4_HOME_LON=repr(self.home[1]),
                   PATH=command_path(self.px4_dir, self.work))
        self.log = open(self.work / "px4.log", "w")
        self.proc = subprocess.Popen([str(self.px4_dir / "bin" / "px4"), "-i", str(self.instance), "-d",
                                      str(self.px4_dir / "etc")], cwd=self.work, env=env, stdin=subprocess.DEVNULL,
                                     stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)

    def wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"PX4 instance {self.instance} exited ({self.proc.returncode}):\n{self.tail()}")
            if "Ready for takeoff" in (self.work / "px4.log").read_text(errors="replace"):
                return
            time.sleep(0.2)
        raise RuntimeError(f"PX4 instance {self.instance} not ready within {timeout_s:.0f} s:\n{self.tail()}")

    def tail(self, lines: int = 30) -> str:
        return "\n".join((self.work / "px4.log").read_text(errors="replace").splitlines()[-lines:])

    def stop(self) -> None:
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        self.log.close()
