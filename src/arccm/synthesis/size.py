"""The size check a formulation makes before it enumerates a monomial: a program whose
Gram blocks alone cannot fit in memory is refused in seconds, not after its formulation."""

from __future__ import annotations

from math import comb

from ..errors import ArccmError
from ..sos.process import available_memory, block_memory, first_order, first_order_solver


def check_size(form) -> None:
    """Refuse a program that cannot fit in memory, naming the first-order solver when its
    blocks would fit (its whole program is estimated again once formulated).

    A lower estimate: the Gram basis of W ⪰ w_lo I alone has about
    C(s + ⌈d/2⌉, ⌈d/2⌉)·C(p_m + ⌈d_θ/2⌉, ⌈d_θ/2⌉) monomials per row, s the number of states
    W depends on (θ counted only when it can stay an indeterminate there: W affine in θ goes
    to Θ's vertices unless ``affine_variables = "sos"``).
    """
    spec = form.spec
    hx, ht = -(-spec.metric.degree // 2), -(-spec.metric.parameter_degree // 2)
    pm = len(form.metric_params) if form.parameters.how == "continuous" else 0
    if spec.metric.parameter_degree <= 1 and spec.synthesis.affine_variables != "sos":
        pm = 0
    s = len(spec.metric.states) if spec.metric.states else len(form.U)
    N = spec.n * comb(s + hx, hx) * comb(pm + ht, ht)
    solver = spec.synthesis.solver
    need, have = block_memory(N, solver), available_memory()
    if not have or need <= 0.9 * have:
        return
    hint, lighter = "", first_order_solver()
    if lighter and not first_order(solver) and block_memory(N, lighter) <= 0.9 * have:
        hint = (
            f', or [synthesis] solver = "{lighter}" (first order: its blocks need about '
            f"{block_memory(N, lighter) / 2**30:.2g} GB; the whole program is estimated once "
            "formulated)"
        )
    raise ArccmError(
        f"{spec.source}: [metric] degree = {spec.metric.degree} (parameter_degree = "
        f"{spec.metric.parameter_degree}) makes Gram blocks of about {N}x{N}; the solve with "
        f"{solver} would need more than {need / 2**30:.3g} GB, {have / 2**30:.1f} GB are "
        f"available; lower the degrees{hint}"
    )
