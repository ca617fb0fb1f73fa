"""bench.units.needed_units: every unit a plan's prediction prices, its lower bound's too."""

import numpy as np
import torch

from ciphernav.bench.units import needed_units
from ciphernav.export.to_program import export_layers, leaf_layers
from ciphernav.fhe import compile as C
from ciphernav.fhe.costs import lower_bound, plan_costs
from ciphernav.models.fhe_student import FHEStudent

SHAPE = (1, 12, 36)


def test_needed_units_cover_the_plan_and_its_lower_bound(insecure_ckks):
    torch.manual_seed(0)
    net = FHEStudent(filters=2, kernel=4, stride=4, hidden=16, latent=16, input_shape=SHAPE,
                     slots=2048)
    net.train()
    with torch.no_grad():
        net(torch.rand(64, *SHAPE))
    net.eval()
    program, _ = export_layers(leaf_layers(net), SHAPE, np.random.default_rng(0).random(
        (32, *SHAPE)))
    plan = C.compile(program, insecure_ckks)
    (params, needed), = needed_units([plan]).items()
    costs = plan_costs(plan)
    used = {k for k, n in costs.total().items() if n}
    bound = {k for k, n in lower_bound(plan, costs).total().items() if n}
    assert params == plan.params
    assert used | bound == needed
    assert bound - used  # the bound hoists rotations the plan does not: priced all the same
