"""fhe.measure: the one measurement loop, its per-frame results and summary."""

import numpy as np
import pytest

from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import compile
from ciphernav.fhe.execute import make_context, make_keys
from ciphernav.fhe.measure import (
    Evaluated,
    FrameResult,
    PlanTarget,
    Reference,
    measure,
    measure_frame,
    summarise,
)
from ciphernav.metrics import r2


class _Doubling:
    """A plaintext stand-in target: 'encrypts' to a list, doubles in two steps, reference 2x
    (layer 'half' off by 0.5)."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def encrypt(self, x):
        self.calls.append("encrypt")
        return [np.asarray(x, float)]

    def evaluate(self, cts):
        self.calls.append("evaluate")
        return Evaluated([cts[0] * 2], (0.25, 0.5), {"half": cts[0] + 0.5})

    def decrypt(self, cts):
        self.calls.append("decrypt")
        return cts[0]

    def reference(self, x):
        self.calls.append("reference")
        return Reference(2 * np.asarray(x, float), {"half": np.asarray(x, float)})


def test_measure_frame_runs_encrypt_evaluate_decrypt_reference_in_order_and_keeps_steps():
    target = _Doubling()
    frame = measure_frame(target, np.array([1.0, 2.0]))
    assert target.calls == ["encrypt", "evaluate", "decrypt", "reference"]
    assert frame.step_seconds == (0.25, 0.5) and frame.eval_seconds == 0.75
    assert frame.layer_mae == {"half": 0.5}
    np.testing.assert_allclose(frame.output, [2.0, 4.0])
    assert frame.bytes_up is None and frame.encrypt_seconds >= 0


def _frame(seconds, out, ref):
    return FrameResult(0.1, seconds, 0.0, 0.2, np.asarray(out, float), np.asarray(ref, float),
                       {"a": float(seconds[0])}, 10, 4)


def test_summarise_takes_medians_of_steps_and_the_one_r2_of_the_outputs():
    rng = np.random.default_rng(0)
    refs = rng.normal(size=(5, 2))
    outs = refs + rng.normal(0, 0.1, (5, 2))
    results = [_frame((float(i), 2.0 * i), o, r) for i, (o, r) in enumerate(zip(outs, refs))]
    s = summarise(results)
    assert s.frames == 5 and s.step_seconds == (2.0, 4.0)
    assert (s.eval_seconds.median, s.eval_seconds.min, s.eval_seconds.max) == (6.0, 0.0, 12.0)
    assert s.r2 == r2(refs, outs) and s.layer_mae == {"a": 2.0}
    assert s.mae == pytest.approx(np.mean(np.abs(outs - refs)))
    assert s.bytes_up == 10 and s.bytes_down == 4


def test_summarise_refuses_no_frames():
    with pytest.raises(ValueError, match="at least one"):
        summarise([])


def test_a_plan_target_times_every_step_and_matches_the_oracle(insecure_ckks):
    rng = np.random.default_rng(3)
    ops = [prog.flatten("flat"), prog.dense("d1", rng.normal(0, 0.3, (4, 6)), np.zeros(4)),
           prog.poly("sq", [0.0, 0.5, 0.2], (-3.0, 3.0), replaces="square"),
           prog.dense("d2", rng.normal(0, 0.3, (2, 4)), np.zeros(2)), prog.output()]
    plan = compile(prog.Program((1, 2, 3), ops), insecure_ckks)
    ctx = make_context(plan)
    target = PlanTarget(ctx, plan, make_keys(ctx, plan))
    seen = []
    results = measure(target, rng.random((2, 1, 2, 3)), count_bytes=True,
                      on_frame=lambda i, r: seen.append(i))
    assert seen == [0, 1]
    assert all(len(r.step_seconds) == len(plan.steps) for r in results)
    assert len(target.step_names()) == len(plan.steps)
    assert set(results[0].layer_mae) >= {"d1", "sq", "d2"}
    s = summarise(results)
    assert s.max_abs < 1e-3 and s.bytes_up > 0 and s.bytes_down > 0
