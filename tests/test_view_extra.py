"""The ``[view]`` extra: a headless installation (no viser, no matplotlib) serves, plans and executes;
``trunkplan view`` and ``render`` then answer with one line naming the extra, exit 2."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest
from tests.view_helpers import write_scene

ROOT = Path(__file__).resolve().parents[1]
EXTRA = ("viser", "matplotlib", "mpl_toolkits")
#: The only places allowed to import the extra's packages.
ALLOWED = {"viewer/viewer.py", "viewer/render.py", "cli/view.py", "cli/render.py", "cli/_view_extra.py"}

#: Run before the code under test: the extra's packages import as they would when not installed.
WITHOUT_EXTRA = textwrap.dedent(f"""
    import importlib.abc, sys

    class NotInstalled(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in {EXTRA!r}:
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
            return None

    sys.meta_path.insert(0, NotInstalled())
""")


def _run_without_extra(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT_EXTRA + textwrap.dedent(code)], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_only_the_viewer_and_its_commands_import_viser_or_matplotlib():
    # the installed package's own folders (not tests/, nor build/ or venvs a checkout may hold)
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    folders = [ROOT.joinpath(*name.split(".")[1:]) for name in packages]
    offenders = []
    for path in sorted({p for folder in folders for p in folder.glob("*.py")}):
        rel = path.relative_to(ROOT).as_posix()
        if rel in ALLOWED:
            continue
        hits = _imports(path) & set(EXTRA)
        if hits:
            offenders.append(f"{rel}: {sorted(hits)}")
    assert not offenders, offenders
    # and the allowed ones really are where the extra is used (the check above looks at real files)
    assert "viser" in _imports(ROOT / "viewer/viewer.py") and "matplotlib" in _imports(ROOT / "viewer/render.py")


def test_headless_installation_serves_plans_and_executes(tmp_path):
    proc = _run_without_extra("""
        from fastapi.testclient import TestClient
        from trunkplan.cli import build_parser
        from trunkplan.service.app import create_app
        from trunkplan.service.settings import Settings

        build_parser()  # every command's options load without the extra
        with TestClient(create_app(Settings(pool_size=1))) as client:
            assert client.get("/v1/health").status_code == 200
            r = client.post("/v1/plans", json={"scene": "fig1-hold-tip", "query": "hold-tip-bend-section-2", "seed": 0})
            assert r.status_code == 200, r.text
            r = client.post("/v1/executions", json={"plan_id": r.json()["id"], "rate_hz": 100})
            assert r.status_code == 202, r.text
        print("ok")
    """, tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-3000:]


@pytest.mark.parametrize(("command", "missing"), [("view", "viser"), ("render", "matplotlib")])
def test_view_and_render_without_the_extra_name_it(tmp_path, command, missing):
    scene = write_scene(tmp_path)
    argv = [command, str(scene)] + (["--out", str(tmp_path / "x.png")] if command == "render" else ["--port", "0"])
    proc = _run_without_extra(f"""
        from trunkplan.cli import main
        sys.exit(main({argv!r}))
    """, tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"trunkplan {command}: needs {missing}, which this installation lacks: "
                     "pip install 'trunkplan[view]'"], proc.stderr
    assert proc.stdout == "" and not (tmp_path / "x.png").exists()
