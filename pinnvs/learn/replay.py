"""A CasADi ``SX`` function replayed, instruction by instruction, on batched torch tensors.

The nominal ADVS vector field is written once (:mod:`pinnvs.augmented`) on the backend shim.
Evaluated directly on torch tensors it runs every term of Eq. 6 as written, zeros included
(hundreds of small tensor operations for the paper model); built as CasADi ``SX`` it simplifies
to its 88 non-trivial instructions. :class:`TorchReplay` runs that instruction list on
``(N,)`` tensor columns, so the PINN's physics loss evaluates the *same* equations, a few times
faster, with torch's autograd through them.
"""
from __future__ import annotations

__all__ = ["TorchReplay"]


def _ops():
    import casadi as ca
    import torch

    return {
        ca.OP_ADD: lambda a, b: a + b, ca.OP_SUB: lambda a, b: a - b,
        ca.OP_MUL: lambda a, b: a * b, ca.OP_DIV: lambda a, b: a / b,
        ca.OP_NEG: lambda a: -a, ca.OP_SQ: lambda a: a * a, ca.OP_TWICE: lambda a: 2 * a,
        ca.OP_INV: lambda a: 1.0 / a, ca.OP_SIN: torch.sin, ca.OP_COS: torch.cos,
        ca.OP_TAN: torch.tan, ca.OP_TANH: torch.tanh, ca.OP_EXP: torch.exp,
        ca.OP_LOG: torch.log, ca.OP_SQRT: torch.sqrt, ca.OP_FABS: torch.abs,
        ca.OP_POW: lambda a, b: a ** b, ca.OP_CONSTPOW: lambda a, b: a ** b,
        ca.OP_ATAN2: torch.atan2, ca.OP_FMIN: torch.minimum, ca.OP_FMAX: torch.maximum,
        ca.OP_ATAN: torch.atan, ca.OP_ASIN: torch.asin, ca.OP_ACOS: torch.acos,
        ca.OP_ASSIGN: lambda a: a,
    }


class TorchReplay:
    """``F(x_1, ..., x_k)`` of a CasADi ``SX`` function on torch batches.

    Args:
        F: a ``casadi.Function`` of dense column-vector inputs and one column output, built
            from ``SX`` (its instruction list is read once).

    Call with tensors ``(N, n_i)`` (one per input); returns ``(N, n_out)``.
    """

    def __init__(self, F):
        import casadi as ca

        if F.n_out() != 1:
            raise ValueError(f"TorchReplay takes a one-output function, got {F.n_out()}")
        table = _ops()
        self.n_out = F.size1_out(0)
        self.out_rows = list(F.sparsity_out(0).row())
        self.n_work = F.sz_w()
        prog = []
        for k in range(F.n_instructions()):
            op = F.instruction_id(k)
            i, o = F.instruction_input(k), F.instruction_output(k)
            if op == ca.OP_INPUT:
                prog.append(("in", o[0], i[0], i[1]))
            elif op == ca.OP_OUTPUT:
                prog.append(("out", i[0], o[0], o[1]))
            elif op == ca.OP_CONST:
                prog.append(("const", o[0], float(F.instruction_constant(k)), None))
            elif op in table:
                prog.append(("op", o[0], table[op], tuple(i)))
            else:
                names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
                raise ValueError(f"TorchReplay: CasADi operation {names.get(op, op)} is not "
                                 "supported")
        self.prog = prog

    def __call__(self, *inputs):
        import torch

        ref = inputs[0]
        w = [None] * self.n_work
        out = [None] * self.n_out
        for kind, a, b, c in self.prog:
            if kind == "in":
                w[a] = inputs[b][..., c]
            elif kind == "op":
                w[a] = b(*[w[j] for j in c])
            elif kind == "const":
                w[a] = b
            else:                                   # out: work a -> output nonzero c
                out[self.out_rows[c]] = w[a]
        cols = [torch.zeros(ref.shape[:-1], dtype=ref.dtype) if v is None else
                (v if isinstance(v, torch.Tensor) else torch.full(ref.shape[:-1], float(v),
                                                                  dtype=ref.dtype))
                for v in out]
        return torch.stack(cols, dim=-1)
