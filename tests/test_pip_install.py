"""Installing with pip: the package resolves without Bullet-Safety-Gym, and a missing
Bullet-Safety-Gym is one line that names the install step (README, "Install with pip")."""

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Run diam with bullet_safety_gym unimportable, as in an environment where only `pip install diam` ran.
WITHOUT_BULLET = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "bullet_safety_gym" or name.startswith("bullet_safety_gym."):
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
sys.meta_path.insert(0, Block())
sys.argv = ["diam", *sys.argv[1:]]
from diam.cli.app import main
main()
"""


def test_missing_bullet_safety_gym_is_one_line_naming_the_step(tmp_path):
    proc = subprocess.run([sys.executable, "-c", WITHOUT_BULLET, "collect", "BallCircle", "--steps", "2048",
                           "--cost-limit", "20", "--out", str(tmp_path / "d.h5")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: the Bullet tasks need Bullet-Safety-Gym"), proc.stderr
    assert "pip install --no-deps bullet-safety-gym==1.4.0" in lines[0]
    assert not (tmp_path / "d.h5").exists()


def test_pip_sees_no_conflicting_pin_in_the_core_dependencies():
    """pip resolves `pip install diam` only when no core dependency pins gymnasium below 1.0;
    Bullet-Safety-Gym (gymnasium~=0.28.1) therefore lives in the `bullet` extra."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(meta["dependencies"]).lower()
    assert "bullet-safety-gym" not in core
    assert meta["optional-dependencies"]["bullet"] == ["bullet-safety-gym==1.4.0"]
