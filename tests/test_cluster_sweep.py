"""Planning-benchmark sweeps as Ray tasks: the same per-run records and OMPL logs as a local run."""

from __future__ import annotations

import pytest
from _cluster_bodies import part

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sweeps(ray_cluster, tmp_path_factory):
    """The module's three bodies in one driver process: a planning sweep, scenes check, a solution map."""
    import shutil

    from trunkplan import locations

    src = locations.scenes_dir()
    folder = tmp_path_factory.mktemp("scenes")
    shutil.copytree(src / "robots", folder / "robots")
    for name in ("error-cases", "fig1-hold-tip"):  # failures the planner reports, and successes
        shutil.copy(src / f"{name}.yaml", folder)
    dirs = {k: tmp_path_factory.mktemp(k) for k in ("sweep", "map")}
    bodies = [["sweep_local_and_ray", {"out": str(dirs["sweep"])}],
              ["scenes_check_local_and_ray", {"folder": str(folder)}],
              ["solution_map_local_and_ray", {"out": str(dirs["map"])}]]
    return {"dirs": dirs, **ray_cluster.call("_cluster_bodies:many", {"bodies": bodies}, timeout=900)}


def _without_time(cells):
    return [{**c, "runs": [{k: v for k, v in r.items() if k != "time"} for r in c["runs"]]} for c in cells]


def _log_body(path):
    """An OMPL log without its time-dependent lines and the time column."""
    keep = []
    for line in path.read_text().splitlines():
        if line.startswith(("Starting at", "Running on")) or "seconds spent" in line:
            continue
        if line.endswith("; "):
            line = "; ".join(line.split("; ")[1:])  # drop the time column
        keep.append(line)
    return keep


def test_sweep_on_ray_has_the_local_records(sweeps):
    r = part(sweeps, "sweep_local_and_ray")
    tmp_path = sweeps["dirs"]["sweep"]
    local, remote = r["local"], r["ray"]
    assert [(c["planner"], c["method"], len(c["runs"])) for c in local] == [
        ("RRTConnect", "redundancy", 2), ("RRTConnect", "baseline-3nD", 1),
        ("KPIECE1", "redundancy", 2), ("KPIECE1", "baseline-3nD", 1)]
    # every run, the redundancy planner's and the 3n-D baseline's: status, length, clearance, tip error bit for bit
    pairs = zip(_without_time(local), _without_time(remote), strict=True)
    differ = [(c["planner"], c["method"], i, a, b) for c, d in pairs
              for i, (a, b) in enumerate(zip(c["runs"], d["runs"], strict=True)) if a != b]
    assert differ == [] and _without_time(remote) == _without_time(local)
    assert all(run["time"] > 0 for c in remote for run in c["runs"])
    assert any(run["status"] == "SUCCESS" for c in local for run in c["runs"])
    assert r["progress"][-1] == "ray: run 6/6" and len(r["progress"]) == 6
    for name, planners in (("fig1-hold-tip.reach-past-the-ball.log", ("redundancy_RRTConnect", "redundancy_KPIECE1")),
                           ("fig1-hold-tip.reach-past-the-ball.baseline-3nD.log",
                            ("baseline-3nD_RRTConnect", "baseline-3nD_KPIECE1"))):
        local_log, ray_log = _blocks(tmp_path / "local" / name), _blocks(tmp_path / "ray" / name)
        assert local_log.keys() == {"header", *planners}
        assert local_log == ray_log  # the header and every planner's properties and runs, times dropped


def _blocks(path) -> dict[str, list[str]]:
    """The log's header and each planner's block (its properties and runs, times dropped)."""
    lines = _log_body(path)
    first = next(k for k, line in enumerate(lines) if line.endswith(" planners")) + 1
    out, name = {"header": lines[:first]}, None
    for line in lines[first:]:
        if name is None:
            name, out[line] = line, []
        elif line == ".":
            name = None
        else:
            out[name].append(line)
    return out


def test_scenes_check_on_ray_has_the_local_report(sweeps):
    r = part(sweeps, "scenes_check_local_and_ray")
    local, remote = r["local"], r["ray"]
    assert local["code"] == remote["code"] == 0, (local["stderr"], remote["stderr"])
    assert remote["report"] == local["report"]
    queries = [q for f in local["report"]["files"] for q in f.get("queries", [])]
    assert len(queries) >= 4 and {q["status"] for q in queries} >= {"SUCCESS"}
    assert "planning on Ray" in remote["stderr"] or remote["report"]["planned"]


def test_solution_map_on_ray_equals_the_local_map(sweeps):
    r = part(sweeps, "solution_map_local_and_ray")
    assert r["local"]["code"] == r["ray"]["code"] == 0, (r["local"]["stderr"], r["ray"]["stderr"])
    assert r["same"] and all(r["same"].values()), r["same"]  # every array: axes, classes, clearance
    local, ray = r["bad"]
    assert local["code"] == ray["code"] == 2, (local, ray)
    assert ray["stderr"] == local["stderr"] and len(local["stderr"].strip().splitlines()) == 1, (local, ray)
    assert "Traceback" not in ray["stderr"] and "cannot be reached" in ray["stderr"]
