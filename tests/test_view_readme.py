"""The commands of the README's viewer section run as written (all but ``trunkplan view``, which serves forever)."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def _commands() -> list[str]:
    block = re.search(r"```sh\n(.*?)```", README.read_text(), re.S).group(1)
    return [c for c in block.replace("\\\n", " ").splitlines() if c.strip()]


def test_readme_commands_run(tmp_path):
    cmds = _commands()
    assert any(c.startswith("trunkplan view ") for c in cmds)
    (tmp_path / "scenes").symlink_to(ROOT / "scenes")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    for cmd in cmds:
        if cmd.startswith("trunkplan view "):
            continue
        assert cmd.startswith("trunkplan "), cmd
        done = subprocess.run(cmd, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, (cmd, done.stderr[-2000:])
        out = shlex.split(cmd.split(">")[0])
        if "--out" in out:
            png = tmp_path / out[out.index("--out") + 1]
            with Image.open(png) as im:
                size = out[out.index("--size") + 1] if "--size" in out else "1000x800"
                assert im.size == tuple(int(v) for v in size.split("x"))
