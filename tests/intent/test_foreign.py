"""People of the second, independently written generator (studies/intent/foreign.py): what they do,
and that intent does not take a hand laid on the grid at rest for a placement."""
import numpy as np
import torch

from shared.contract.messages import HumanSkeleton
from shared.runtime.config import Settings
from studies.intent.foreign import ForeignPerson, plan_session, run_session, skeletons

torch.set_num_threads(1)


def test_a_session_rests_reaches_each_target_and_never_names_a_placement():
    settings = Settings()
    p = ForeignPerson(3, settings, rest_style="on_grid")
    reaches, fidgets, glances = plan_session(p, placements=3, first_rest_s=5.0)
    stream = skeletons(p, reaches, fidgets, glances)
    assert all(sk.placement_id is None and sk.side == p.side for sk in stream)
    HumanSkeleton.decode(stream[0].encode())
    by_t = {round(sk.t * 30): sk for sk in stream}
    for e in reaches:
        at = by_t[round(e.t_arrive * 30) + 1]
        assert np.linalg.norm(at.palm - e.target) < 0.01  # the cube goes down where it was meant to
        assert by_t[round(e.t0 * 30) - 2].holding and not by_t[round(e.t_done * 30)].holding
    rest = by_t[round((reaches[0].t0 - 2.0) * 30)].palm
    x0 = settings.grid.x0 + settings.grid.n * settings.grid.cell
    assert x0 - 0.06 < rest[0] < x0 + 0.02 and abs(rest[2] - settings.grid.table_z - 0.03) < 0.04  # on the far row


def test_a_palm_laid_on_the_grid_at_rest_is_not_read_as_a_placement():
    from services.intent.checkpoint import CORE_CHECKPOINT

    core = {"checkpoint": CORE_CHECKPOINT}
    variants = {"core model alone": {**core, "rest_gate": False}, "core model, gated": {**core, "rest_gate": True},
                "shipped model, gated": {"rest_gate": True}}
    runs = {name: run_session(1, Settings(intent=intent), placements=2, first_rest_s=12.0, rest_style="on_grid")
            for name, intent in variants.items()}
    share = {name: r["rest_fired"] / r["rest_frames"] for name, r in runs.items()}
    # a model that never saw a hand rest on the grid takes it for a cube put down; the rest gate does not
    assert share["core model alone"] > 0.3, share
    assert share["core model, gated"] < 0.1 and share["shipped model, gated"] < 0.1, share
    for name in ("core model, gated", "shipped model, gated"):  # the reaches are still read
        assert all(row["error_at_release"] <= 1.0 for row in runs[name]["reaches"]), (name, runs[name]["reaches"])
