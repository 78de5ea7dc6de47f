"""One short benchmark course per formation through the simulated headless run.

Pins the properties the formation benchmark (benchmarks/formation.py) reports:
the default controller holds the gap, never loses the leader, never collides,
and does not win by slowing the leader down.
"""

import pytest

from emir_console.formation import FormationMode
from emir_console.headless import RunOptions, run_simulated
from emir_console.joystick import parse_script

# A 16 s gentle course: straight at 40 %, a left arc (r = 5 %), straight again.
COURSE = parse_script("t,x,y\n0,0,0\n1,0,40\n5,10,40\n12,0,40\n16,0,0\n")


def _run(controller: str, formation: FormationMode) -> dict:
    summary = run_simulated(
        RunOptions(script=COURSE, formation=formation, controller=controller, seed=1)
    )
    truth = summary["followers"]["blue"]["truth"]
    return {
        "gap_rms_cm": truth["gap_error_cm"]["rms"],
        "loss_events": truth["loss_events"],
        "collisions": summary["collisions"],
        "leader_path_m": summary["leader_path_m"],
    }


@pytest.mark.parametrize("formation", [FormationMode.BEHIND, FormationMode.BESIDE])
def test_default_holds_formation_on_a_short_course_without_slowing_the_leader(formation):
    thesis = _run("thesis", formation)
    default = _run("default", formation)
    assert default["gap_rms_cm"] < 3.0
    assert default["gap_rms_cm"] < thesis["gap_rms_cm"]
    assert default["loss_events"] == 0
    assert default["collisions"] == 0
    assert default["leader_path_m"] >= 0.9 * thesis["leader_path_m"]
