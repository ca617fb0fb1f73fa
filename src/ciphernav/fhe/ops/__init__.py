"""The Program ops, one module each, and `RULES`: the one table from an op's kind to its rule.

Each module holds its kind's builder, shape rule, plaintext oracle, compile step and the
encrypted steps that call its kernel, with their depth and rotations in its docstring:

- `conv2d`, `dense`: linear maps (`linear`: the weights folding and step they share);
- `poly`, `relu_compare`: activations (`activation`: the affine step they share);
- `reshape`: flatten and reshape, free;
- `output`: the end of the Program;
- `bootstrap`: the step compile places where the chain runs out (not a Program op).

Adding an op: one module with its builder, `OpRule` and steps, plus one line below.
"""

from __future__ import annotations

from ciphernav.fhe.ops import conv2d, dense, output, poly, relu_compare, reshape
from ciphernav.fhe.ops.base import Op, OpRule, ProgramError

#: kind -> rule, in the order error messages list them
RULES: dict[str, OpRule] = {rule.kind: rule for rule in (
    conv2d.RULE,
    dense.RULE,
    poly.RULE,
    relu_compare.RULE,
    reshape.FLATTEN,
    reshape.RESHAPE,
    output.RULE,
)}


def rule_of(op: Op) -> OpRule:
    """The rule of `op`'s kind (ProgramError for a kind no module defines)."""
    rule = RULES.get(op.kind)
    if rule is None:
        raise ProgramError(f"op {op.name!r} has unknown kind {op.kind!r} "
                           f"(known: {', '.join(RULES)})")
    return rule
