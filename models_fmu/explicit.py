"""Implicit DAE residuals -> explicit ODE, output and Jacobian functions.

The residuals F(der(x), z, t, x, u, p) = 0 are matched (each equation to one unknown),
sorted into strongly connected blocks (Tarjan, i.e. BLT form) and solved block by
block. A block linear in its own unknowns is solved symbolically; a block that is
nonlinear in its unknowns would need a Newton solve inside the FMU, which the C shell
does not do, so it is reported as an error naming the variables.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from .frontend import FlatModel, ModelError


@dataclass
class ExplicitModel:
    flat: FlatModel
    ode: ca.Function  # (t, x, u, p) -> xdot
    out: ca.Function  # (t, x, u, p) -> z  (algebraics then calculated parameters)
    jac: ca.Function  # (t, x, u, p) -> d xdot / d x  (dense)
    n_blocks: int


def _tarjan(n: int, edges: list[list[int]]) -> list[list[int]]:
    """Strongly connected components, each after every component it depends on."""
    index = [-1] * n
    low = [0] * n
    on_stack = [False] * n
    stack: list[int] = []
    order: list[list[int]] = []
    counter = 0
    for root in range(n):
        if index[root] != -1:
            continue
        work = [(root, 0)]
        while work:
            node, child = work.pop()
            if child == 0:
                index[node] = low[node] = counter
                counter += 1
                stack.append(node)
                on_stack[node] = True
            recurse = False
            for i in range(child, len(edges[node])):
                nxt = edges[node][i]
                if index[nxt] == -1:
                    work.append((node, i + 1))
                    work.append((nxt, 0))
                    recurse = True
                    break
                if on_stack[nxt]:
                    low[node] = min(low[node], index[nxt])
            if recurse:
                continue
            if low[node] == index[node]:
                comp = []
                while True:
                    top = stack.pop()
                    on_stack[top] = False
                    comp.append(top)
                    if top == node:
                        break
                order.append(comp)
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
    return order


def make_explicit(flat: FlatModel) -> ExplicitModel:
    """Solve the flat model's residuals for der(x) and the algebraic variables."""
    sym = flat.symbols
    x_mx = [sym[v.name] for v in flat.states]
    u_mx = [sym[v.name] for v in flat.inputs]
    p_mx = [sym[v.name] for v in flat.parameters]
    w_names = [f"der({v.name})" for v in flat.states] + [v.name for v in flat.algebraics]
    w_mx = [flat.der_symbols[v.name] for v in flat.states] + [sym[v.name] for v in flat.algebraics]

    # Calculated parameters may refer to each other: substitute until only free ones remain.
    calc_syms = [sym[v.name] for v in flat.calculated]
    calc_vals = [flat.calculated_exprs[v.name] for v in flat.calculated]
    if calc_syms:
        for _ in range(len(calc_syms) + 1):
            calc_vals = ca.substitute(calc_vals, calc_syms, calc_vals)
        if any(ca.depends_on(e, ca.vertcat(*calc_syms)) for e in calc_vals):
            raise ModelError(f"{flat.name}: calculated parameters depend on each other in a cycle")
    residuals = flat.residuals
    if calc_syms:
        residuals = ca.substitute(residuals, calc_syms, calc_vals)

    def cat(xs):
        return ca.vertcat(*xs) if xs else ca.MX(0, 1)

    t_mx = flat.time
    implicit = ca.Function("F", [cat(w_mx), t_mx, cat(x_mx), cat(u_mx), cat(p_mx)],
                           [cat(residuals)]).expand()
    calc_fun = ca.Function("C", [cat(p_mx)], [cat(calc_vals) if calc_vals else ca.MX(0, 1)]).expand()

    nw, nx, nu, np_ = len(w_mx), len(x_mx), len(u_mx), len(p_mx)
    if len(residuals) != nw:
        raise ModelError(f"{flat.name}: {len(residuals)} equations for {nw} unknowns "
                         f"(the model is not balanced)")
    w = ca.SX.sym("w", nw)
    t = ca.SX.sym("t")
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", np_)
    res = implicit(w, t, x, u, p)

    incidence = ca.jacobian(res, w).sparsity()
    rows, cols = (np.asarray(a, dtype=int) for a in incidence.get_triplet())
    graph = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nw, nw))
    match = maximum_bipartite_matching(graph, perm_type="column")  # eq -> unknown
    unmatched = [i for i in range(nw) if match[i] < 0]
    if unmatched:
        names = sorted(set(w_names) - {w_names[j] for j in match if j >= 0})
        raise ModelError(f"{flat.name}: structurally singular; no equation determines {names}")
    eq_of = {int(match[i]): i for i in range(nw)}
    deps = [[eq_of[int(c)] for c in cols[rows == i] if eq_of[int(c)] != i] for i in range(nw)]
    blocks = _tarjan(nw, deps)

    solved: dict[int, ca.SX] = {}
    for block in blocks:
        unknowns = [int(match[i]) for i in block]
        r = ca.vertcat(*[res[i] for i in block])
        known = list(solved)
        if known:
            r = ca.substitute(r, ca.vertcat(*[w[j] for j in known]),
                              ca.vertcat(*[solved[j] for j in known]))
        wu = ca.vertcat(*[w[j] for j in unknowns])
        jac_b = ca.jacobian(r, wu)
        if ca.depends_on(jac_b, wu):
            raise ModelError(f"{flat.name}: nonlinear algebraic loop in "
                             f"{[w_names[j] for j in unknowns]}; rewrite it explicitly")
        r0 = ca.substitute(r, wu, ca.DM.zeros(len(unknowns)))
        value = -r0 / jac_b if len(unknowns) == 1 else -ca.solve(jac_b, r0)
        for k, j in enumerate(unknowns):
            solved[j] = value[k]

    sol = ca.vertcat(*[solved[j] for j in range(nw)]) if nw else ca.SX(0, 1)
    xdot = sol[:nx]
    z = ca.vertcat(sol[nx:], calc_fun(p))
    args = [t, x, u, p]
    names = ["t", "x", "u", "p"]
    tag = flat.name
    ode = ca.Function(f"{tag}_ode", args, [xdot], names, ["xdot"])
    out = ca.Function(f"{tag}_out", args, [z], names, ["z"])
    jac = ca.Function(f"{tag}_jac", args, [ca.densify(ca.jacobian(xdot, x))], names, ["J"])
    return ExplicitModel(flat, ode, out, jac, len(blocks))
