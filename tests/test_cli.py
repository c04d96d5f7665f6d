import subprocess
import sys


def test_companion_help_lists_every_subcommand():
    out = subprocess.run(
        [sys.executable, "-m", "companion", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for name in ("sim", "run", "swarm", "mission", "bench"):
        assert name in out
