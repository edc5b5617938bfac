"""The layers hold at run time: a policy builds without the simulator, the simulator runs without torch.

``lint-imports`` (contracts in pyproject.toml, run by CI) checks every import statement; these check what a
fresh interpreter actually loads, and that nothing sets MuJoCo's rendering back end as a side effect.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # each test starts a fresh interpreter

PROBE = """
import json, os, sys
import {module}
{build}
heavy = ("mujoco", "mink", "gymnasium", "torch", "biroad.sim", "biroad.data")
print(json.dumps({{"loaded": [m for m in heavy if m in sys.modules], "MUJOCO_GL": os.environ.get("MUJOCO_GL")}}))
"""


def _probe(module: str, build: str = "") -> dict:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(module=module, build=build)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    ("module", "build"),
    [
        ("biroad.nn", ""),
        ("biroad.policies", ""),
        ("biroad.policies", "biroad.policies.make_policy('flow_actor', 'debug')"),
        ("biroad.policies.checkpoint", ""),
    ],
)
def test_policies_and_nn_load_no_simulator(module, build):
    got = _probe(module, build)
    assert got == {"loaded": ["torch"], "MUJOCO_GL": None}


@pytest.mark.parametrize("module", ["biroad.constants", "biroad.roles"])
def test_the_shared_names_load_nothing_heavy(module):
    assert _probe(module) == {"loaded": [], "MUJOCO_GL": None}


def test_the_simulator_loads_no_torch():
    got = _probe("biroad.sim", "biroad.sim.make('handover', image_size=32)")
    assert "torch" not in got["loaded"] and "mujoco" in got["loaded"]


def test_a_command_loads_only_what_its_options_need():
    got = _probe("biroad.cli.main", "biroad.cli.main.build_parser(only='report').parse_args(['report', 'r.json'])")
    assert got["loaded"] == [] and got["MUJOCO_GL"] is None
