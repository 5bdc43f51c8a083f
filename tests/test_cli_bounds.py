"""Every number a command line takes is bounded: out of range is one line naming the option, exit 2.

(Found by a new user's walkthrough: each of these used to end in a traceback, or to run on.)
"""

from __future__ import annotations

from pathlib import Path

import pytest
from trunkplan.cli import main as cli

PLAN = ["plan", "fig1-hold-tip", "--query", "hold-tip-bend-section-2"]


@pytest.mark.parametrize("argv, option", [
    (PLAN + ["--seed", "-1"], "--seed"),
    (PLAN + ["--seed", "-1", "--attempts", "2"], "--seed"),
    (PLAN + ["--seed", "99999999999999999999999"], "--seed"),
    (PLAN + ["--attempts", "9"], "--attempts"),
    (PLAN + ["--attempts", "100000", "--time-limit", "1"], "--attempts"),
    (PLAN + ["--time-limit", "inf"], "--time-limit"),
    (PLAN + ["--time-limit", "nan"], "--time-limit"),
    (PLAN + ["--time-limit", "1e9"], "--time-limit"),
    (["controller-sim", "--port", "99999"], "--port"),
    (["controller-sim", "--port", "0", "--rate-hz", "0"], "--rate-hz"),
    (["controller-sim", "--port", "0", "--rate-hz", "-5"], "--rate-hz"),
    (["controller-sim", "--port", "0", "--tau", "-1"], "--tau"),
    (["controller-sim", "--port", "0", "--tau", "nan"], "--tau"),
    (["controller-sim", "--port", "0", "--watchdog-ms", "-1"], "--watchdog-ms"),
    (["controller-sim", "--port", "0", "--robot", "nope"], "--robot"),
    (["controller-sim", "--port", "0", "--realtime-priority", "0"], "--realtime-priority"),
    (["controller-sim", "--port", "0", "--realtime-priority", "500"], "--realtime-priority"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_out_of_range_options_are_one_line_and_exit_2(capsys, argv, option):
    assert cli(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert option in err
    assert str(Path.cwd()) not in err  # a name stays a name: "--robot nope" is not a path of the working folder


def test_the_cli_and_the_api_take_the_same_number_of_attempts():
    from trunkplan.planner.plan import MAX_ATTEMPTS
    from trunkplan.service.schemas import PlanRequest

    field = PlanRequest.model_fields["attempts"]
    assert [m.le for m in field.metadata if hasattr(m, "le")] == [MAX_ATTEMPTS]


def test_the_largest_seed_plans_with_every_attempt(capsys):
    from trunkplan.planner.plan import MAX_SEED

    assert cli(PLAN + ["--seed", str(MAX_SEED), "--attempts", "2", "--json"]) == 0
    assert '"status": "SUCCESS"' in capsys.readouterr().out


def test_controller_sim_warns_off_loopback_only():
    from trunkplan.cli.serve import is_loopback  # what controller-sim asks, as serve does

    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.0.2", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "10.1.2.3", "example.org"))
