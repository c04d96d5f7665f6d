"""Real PX4 SITL vehicles for a swarm: the build folder, free instance numbers, one SIH process each.

A PX4 SITL build folder (`build/px4_sitl_default`, or a copy of it) holds `bin/px4` and `etc/`.
One `bin/px4 -i N -d etc` with PX4_SIM_MODEL=sihsim_quadx is one complete virtual quadrotor:
PX4's own simulator-in-hardware runs the physics inside the process. What the launcher must
get right, all of it taken from PX4's own startup code:

- Instance numbers are unique on the machine. A running PX4 holds a lock on
  `/tmp/px4_lock-N` (PX4 writes that path, whatever TMPDIR says, and a network namespace does
  not separate it); v1.16 takes it with fcntl F_SETLK, older builds with flock. N is free
  when neither kind of lock is held and every UDP port instance N binds is free.
- Ports (etc/init.d-posix/px4-rc.mavlink): the API/offboard link listens on 14580+N and sends
  to 14540+N, except that every instance above 9 sends to 14549, one port for all of them.
  PX4 answers the first sender on loopback for good, so an agent on an instance above 9
  connects out to 14580+N (MAVSDK udpout) and must be the first to talk to it: the launcher
  therefore never probes the API port, it waits for "Ready for takeoff!" in PX4's output.
- Home: PX4_HOME_LAT / PX4_HOME_LON / PX4_HOME_ALT set SIH_LOC_LAT0 / LON0 / H0
  (etc/init.d-posix/px4-rc.sihsim), so each vehicle starts where the scenario puts it.
- PX4 runs its module commands (`px4-param`, ...) from the folder of the binary it was
  started as. A build folder copied without its symlinks has those commands as plain files
  and PX4 cannot run a single one; the launcher starts PX4 through links of its own in the
  run directory, which works for intact and flattened folders alike.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import socket
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from companion.errors import ConfigError
from companion.geo import GeoOrigin
from companion.swarm.procs import Child

PX4_DIR_ENV = "COMPANION_PX4_DIR"
PX4_INSTANCES_ENV = "COMPANION_PX4_INSTANCES"

LOCK_DIR = Path("/tmp")  # PX4's LOCK_FILE_PATH is "/tmp/px4_lock" (platforms/posix main.cpp)
MAX_INSTANCE = 254       # system id N + 1 must fit MAVLink's 1..255
# Instance 0 is what a user's own `make px4_sitl` starts: leave it to them.
DEFAULT_INSTANCES = (1, MAX_INSTANCE)

SIH_ENV = {"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"}
READY_TEXT = "Ready for takeoff!"
ALREADY_RUNNING_TEXT = "PX4 server already running for instance"

# Paths inside the build folder that a SIH quadrotor needs.
_REQUIRED = (
    ("bin/px4", "the PX4 binary"),
    ("etc/init.d-posix/rcS", "PX4's SITL startup script"),
    ("etc/init.d-posix/px4-rc.sihsim", "the SIH simulator's startup script"),
)


class Px4StartError(RuntimeError):
    """A PX4 instance did not come up (it exited, lost its instance number, or timed out)."""


@dataclass(frozen=True)
class Px4Build:
    """A validated PX4 SITL build folder."""

    root: Path

    @property
    def binary(self) -> Path:
        return self.root / "bin" / "px4"

    @property
    def etc(self) -> Path:
        return self.root / "etc"

    def command_names(self) -> list[str]:
        """PX4's module commands (`px4-param`, ...) and `px4-alias.sh`, as the build installs them."""
        return sorted(p.name for p in (self.root / "bin").iterdir() if p.name.startswith("px4-"))


def find_px4_build(value: str | os.PathLike[str]) -> Px4Build:
    """Validate a PX4 SITL build folder; ConfigError naming the folder and what is missing."""
    root = Path(value).expanduser()
    where = str(root)
    if not root.is_dir():
        raise ConfigError(where, "--px4", "no such folder (give a PX4 SITL build folder, "
                                          "e.g. PX4-Autopilot/build/px4_sitl_default)")
    for rel, what in _REQUIRED:
        if not (root / rel).is_file():
            raise ConfigError(where, "--px4", f"has no {rel} ({what}): not a PX4 SITL build folder")
    if not os.access(root / "bin" / "px4", os.X_OK):
        raise ConfigError(where, "--px4", "bin/px4 is not executable")
    airframes = root / "etc" / "init.d-posix" / "airframes"
    if not any(airframes.glob(f"*_{SIH_ENV['PX4_SIM_MODEL']}")):
        raise ConfigError(where, "--px4", f"etc/init.d-posix/airframes has no "
                                          f"*_{SIH_ENV['PX4_SIM_MODEL']} airframe (SIH quadrotor)")
    return Px4Build(root.resolve())


def parse_instance_range(text: str) -> tuple[int, int]:
    """"LO-HI" (inclusive) or "N" -> (lo, hi); ValueError with the reason."""
    parts = text.strip().split("-")
    try:
        if len(parts) == 1:
            lo = hi = int(parts[0])
        elif len(parts) == 2:
            lo, hi = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise ValueError(f"PX4 instance range {text!r} must be LO-HI or N (integers)") from None
    if not 0 <= lo <= hi <= MAX_INSTANCE:
        raise ValueError(f"PX4 instance range {text!r} must lie within 0-{MAX_INSTANCE}, LO <= HI")
    return lo, hi


# ------------------------------------------------------------------------------ instances

def api_remote_port(instance: int) -> int:
    """Where PX4's API/offboard link sends (px4-rc.mavlink)."""
    return 14540 + instance if instance <= 9 else 14549


def bound_udp_ports(instance: int) -> dict[str, int]:
    """Every UDP port PX4 instance N binds (px4-rc.mavlink), by link."""
    return {"api": 14580 + instance, "gcs": 18570 + instance, "payload": 14280 + instance,
            "gimbal": 13030 + instance, "sih_display": 19450 + instance}


def agent_url(instance: int) -> str:
    """The MAVSDK address an agent flies PX4 instance N with.

    Up to 9, PX4 sends to 14540+N, which the agent listens on. Above 9 every instance sends
    to 14549, so the agent connects out to the instance's own 14580+N and PX4 answers it."""
    if instance <= 9:
        return f"udpin://127.0.0.1:{api_remote_port(instance)}"
    return f"udpout://127.0.0.1:{bound_udp_ports(instance)['api']}"


def lock_path(instance: int, lock_dir: Path = LOCK_DIR) -> Path:
    return lock_dir / f"px4_lock-{instance}"


_FLOCK = "hhqqi4x"  # struct flock on 64-bit Linux: l_type, l_whence, l_start, l_len, l_pid


def lock_held(instance: int, lock_dir: Path = LOCK_DIR) -> bool:
    """Whether a running PX4 holds instance N's lock file (either kind PX4 has used)."""
    try:
        fd = os.open(lock_path(instance, lock_dir), os.O_RDWR)
    except FileNotFoundError:
        return False
    except PermissionError:
        return True  # somebody else's file we cannot even open: treat as taken
    try:
        # v1.16: the server keeps an fcntl write lock; F_GETLK reports it without taking it.
        query = struct.pack(_FLOCK, fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0)
        l_type = struct.unpack(_FLOCK, fcntl.fcntl(fd, fcntl.F_GETLK, query))[0]
        if l_type != fcntl.F_UNLCK:
            return True
        # Older builds: flock(LOCK_EX | LOCK_NB), as their is_server_running() probes it.
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))  # PX4 binds INADDR_ANY
        except OSError:
            return False
    return True


def instance_busy(instance: int, lock_dir: Path = LOCK_DIR) -> str | None:
    """Why instance N cannot be used now, or None when it is free."""
    if lock_held(instance, lock_dir):
        return f"{lock_path(instance, lock_dir)} is held by a running PX4"
    ports = dict(bound_udp_ports(instance))
    if instance <= 9:
        ports["agent"] = api_remote_port(instance)  # the agent binds it
    for link, port in ports.items():
        if not _udp_port_free(port):
            return f"UDP port {port} ({link} link) is in use"
    return None


def allocate_instances(count: int, instances: tuple[int, int] = DEFAULT_INSTANCES,
                       lock_dir: Path = LOCK_DIR, exclude: Iterable[int] = ()) -> list[int]:
    """`count` free instance numbers from `instances` (inclusive), lowest first."""
    lo, hi = instances
    skip = set(exclude)
    chosen: list[int] = []
    busy: list[str] = []
    for n in range(lo, hi + 1):
        if len(chosen) == count:
            break
        if n in skip:
            continue
        why = instance_busy(n, lock_dir)
        if why is None:
            chosen.append(n)
        else:
            busy.append(f"{n}: {why}")
    if len(chosen) < count:
        detail = "; ".join(busy[:5]) + ("; ..." if len(busy) > 5 else "")
        raise Px4StartError(f"{count} PX4 instances wanted, only {len(chosen)} free in "
                            f"{lo}-{hi} ({detail or 'the range is too small'})")
    return chosen


# ------------------------------------------------------------------------------- vehicles

@dataclass
class Px4Vehicle:
    """One agent's PX4 instance: what the launcher decided, and the process once started."""

    index: int                      # agent index (0-based)
    instance: int
    home: tuple[float, float, float]  # lat [deg], lon [deg], alt AMSL [m]
    workdir: Path
    child: Child | None = None

    @property
    def agent_id(self) -> int:
        return self.index + 1

    @property
    def system_id(self) -> int:
        return self.instance + 1    # rcS: MAV_SYS_ID = px4_instance + 1

    @property
    def url(self) -> str:
        return agent_url(self.instance)

    @property
    def name(self) -> str:
        return f"px4-{self.instance}"

    def summary(self) -> dict[str, object]:
        c = self.child
        return {"agent": self.agent_id, "instance": self.instance, "system_id": self.system_id,
                "url": self.url, "pid": None if c is None else c.pid,
                "exit_code": None if c is None else c.returncode,
                "home": list(self.home), "workdir": str(self.workdir),
                "log": None if c is None or c.log_path is None else str(c.log_path)}


def plan_vehicles(indices: list[int], starts: list[tuple[float, float]], origin: GeoOrigin,
                  instances: list[int], run_dir: Path) -> list[Px4Vehicle]:
    """One PX4 vehicle per agent index, its home at the agent's world start position."""
    out = []
    for index, (x, y), n in zip(indices, starts, instances, strict=True):
        lat, lon = origin.world_to_global(x, y)
        out.append(Px4Vehicle(index=index, instance=n, home=(lat, lon, origin.alt_m),
                              workdir=run_dir / "px4" / f"instance-{n}"))
    return out


def fresh_dir(path: Path) -> None:
    """`path` as a new, empty folder (a run directory given again holds the last run's)."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)


def link_px4_commands(build: Px4Build, dest: Path) -> Path:
    """`dest/px4` -> the build's binary and one `px4-<module>` -> px4 link per module command
    (the layout PX4's build installs); returns the binary's path to start PX4 as."""
    fresh_dir(dest)
    binary = dest / "px4"
    binary.symlink_to(build.binary)
    for name in build.command_names():
        if name.endswith(".sh"):
            (dest / name).symlink_to(build.root / "bin" / name)  # px4-alias.sh: a real script
        else:
            (dest / name).symlink_to("px4")
    return binary


def px4_argv(binary: Path, build: Px4Build, instance: int) -> list[str]:
    return [str(binary), "-i", str(instance), "-d", str(build.etc)]


def px4_env(home: tuple[float, float, float], base: Mapping[str, str]) -> dict[str, str]:
    lat, lon, alt = home
    return {**base, **SIH_ENV, "PX4_HOME_LAT": f"{lat:.9f}", "PX4_HOME_LON": f"{lon:.9f}",
            "PX4_HOME_ALT": f"{alt:.3f}"}


def ready_line(line: str) -> bool:
    """PX4's commander says it is ready; a lost instance number is an error, not a wait."""
    if ALREADY_RUNNING_TEXT in line:
        raise Px4StartError(f"another PX4 took the instance number first: {line.strip()}")
    return READY_TEXT in line
