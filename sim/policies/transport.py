"""The min-cost program the two LP rebalancers solve (CostSensitive and FluidLP).

Each station i has a supply s_i (what the policy counts as its vehicles) and a
target g_i; only idle vehicles can move. The program

    minimise  sum_ij t_ij y_ij
    s.t.      s_i + sum_{j != i} (y_ji - y_ij) >= g_i   for every station i,
              sum_j y_ij <= idle_i,  y_ij >= 0 integer,

sends the fewest vehicle-seconds of empty travel that bring every station up to
its target. A policy defines s and g (:meth:`TargetLP.targets`); this module
solves the program, over all pairs i != j or, with ``pairs_mode``
``surplus_to_short``, only from stations above their target to stations below
it: an exact reformulation wherever travel times obey the triangle inequality
(whole-second rounding can break it by a second), and a much smaller program on
large networks.

Infeasibility. When the idle vehicles cannot lift every station to its target
the program has no solution. We therefore solve its elastic form: one slack
u_i >= 0 per station below target, added to the left-hand side and charged
P = t_max * (sum idle + 1) per unit in the objective. P exceeds the cost of
any dispatch, so whenever the original program is feasible the elastic
optimum has u = 0 and *is* the original optimum; otherwise it covers as much
of the shortfall as the idle vehicles allow, then at least travel time. Such
decisions are counted (``shortfall``). Decisions where every station already
meets its target need no solve (y = 0, counted as ``trivial``).

Ties. Many plans often cost the same (integer travel times, symmetric
distances). Each t_ij is perturbed by a fixed eps_ij with sum over any plan
< 1, which keeps every cheapest plan cheapest but makes the optimum unique, so
the answer depends neither on HiGHS's pivoting nor on batching.

Solver. HiGHS through its own Python binding (``highspy``), one solver object
per policy that every decision reuses: scipy's ``milp`` wrapper costs about
1 ms per call whatever the program's size, more than HiGHS's solve of a
20-zone program (docs/performance.md). The episodes of a batch that need a
solve at the same decision step go into one block-diagonal program (their
blocks are independent, so its optimum is each block's optimum). The constraint matrix is a network
matrix (totally unimodular: substitute z_i = sum_j y_ij and each column has
one +1 in a balance row and one in a definition row), so every basic optimal
solution of the LP relaxation is integral; we solve the relaxation first
(much faster than HiGHS's MIP driver), check integrality, and re-solve with
every column integer if any entry is fractional (counted as
``integral_resolves``: a guard, which total unimodularity says a basic
optimum never needs). A solver time limit (``time_limit_s``) that stops HiGHS
with a solution keeps it (``time_limit``); one that stops it without a
solution, or any other failure, falls back to y = 0 (``failed``). All
counters are reported per run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import highspy
import numpy as np

from sim.policies.base import Decision, DecisionBatch, Policy, PolicyConfig
from sim.scenario import Scenario

COUNTERS = ("decisions", "trivial", "solved", "shortfall", "integral_resolves", "time_limit", "failed")
#: The seed of the fixed tie-breaking perturbation (any fixed seed does; this one is the date of Zhang
#: and Pavone's paper, 2016-05-16).
TIE_SEED = 20160516


@dataclass
class _Program:
    """The elastic program of one episode's decision, as one block of a batched LP."""

    idle: np.ndarray
    I: np.ndarray  # origins of the y variables
    J: np.ndarray  # their destinations
    c: np.ndarray  # costs of y, then of the slacks
    index: np.ndarray  # the constraint matrix column by column: each nonzero's row,
    value: np.ndarray  # its value,
    count: np.ndarray  # and each column's number of nonzeros
    lb: np.ndarray
    ub: np.ndarray

    @property
    def nv(self) -> int:
        return len(self.I)

    @property
    def size(self) -> int:
        return len(self.c)


class TargetLP(Policy):
    """A policy that solves the module's program every decision; subclasses define :meth:`targets`."""

    uses_neighbors = False  # the program is over the complete graph
    #: HiGHS's presolve: on a transportation problem of a few hundred columns it costs more than it saves
    #: (benchmarks/bench_sim.py); a subclass may turn it off.
    presolve: ClassVar[bool] = True

    def __init__(self, scenario: Scenario, config: PolicyConfig):
        super().__init__(scenario, config)
        n = self.n
        self.tt = np.asarray(scenario.tt, np.float64)
        self._pairs = np.array([(i, j) for i in range(n) for j in range(n) if i != j], np.int64).reshape(-1, 2)
        self._tie = np.random.default_rng(TIE_SEED).uniform(0.01, 1.0, size=(n, n))
        self.reset()

    def reset(self) -> None:
        self.counts = dict.fromkeys(COUNTERS, 0)

    def diagnostics(self) -> dict[str, int]:
        return dict(self.counts)

    @property
    def pairs_mode(self) -> str:
        """``all`` pairs i != j, or ``surplus_to_short`` (module docstring)."""
        raise NotImplementedError

    @property
    def time_limit_s(self) -> float | None:
        """HiGHS's time limit per solve (None: none)."""
        raise NotImplementedError

    def targets(self, d: Decision) -> tuple[np.ndarray, np.ndarray | int]:
        """(s, g) of one episode's decision: each station's supply and its target (one number: every station's)."""
        raise NotImplementedError

    def decide(self, d: Decision) -> np.ndarray:
        return self.decide_batch(DecisionBatch(
            t=np.array([d.t]), p=d.p[None], v=d.v[None], in_transit=d.in_transit[None], due=d.due[None],
            fleet=d.fleet))[0]

    def decide_batch(self, db: DecisionBatch) -> np.ndarray:
        """One LP for all episodes that need a solve: block-diagonal, so each block is its own optimum."""
        y = np.zeros((db.batch_size, self.n, self.n), np.int64)
        blocks: list[tuple[int, _Program]] = []
        for b in range(db.batch_size):
            if db.active is not None and not db.active[b]:
                continue
            self.counts["decisions"] += 1
            d = db.episode(b)
            idle = np.asarray(d.v, np.int64)
            supply, target = self.targets(d)
            target = np.broadcast_to(np.asarray(target, np.int64), (self.n,))
            short = np.flatnonzero(supply < target)
            if short.size == 0 or idle.sum() == 0:
                self.counts["trivial"] += 1
                continue
            blocks.append((b, self._program(idle, supply, target, short)))
        if blocks:
            self._solve(blocks, y)
        return y

    def _program(self, idle, supply, target, short) -> _Program:
        n = self.n
        if self.pairs_mode == "surplus_to_short":
            # Every (surplus station with idle vehicles, short station) pair, in the order of the full list.
            src = np.flatnonzero((idle > 0) & (supply > target))
            I, J = np.repeat(src, len(short)), np.tile(short, len(src))
        else:
            pairs = self._pairs[idle[self._pairs[:, 0]] > 0]  # only idle vehicles can leave
            I, J = pairs[:, 0], pairs[:, 1]
        nv, ns = len(I), len(short)
        penalty = float(self.tt.max()) * (float(idle.sum()) + 1.0)
        # Costs are integers; adding eps_ij < 1 / (sum idle + 1) per vehicle changes a plan's cost by
        # less than 1, so it only breaks ties between equally cheap plans (and does so generically).
        eps = self._tie[I, J] / (float(idle.sum()) + 1.0)
        c = np.concatenate([self.tt[I, J] + eps, np.full(ns, penalty)])
        # Rows 0..n-1: balance  s_i + in_i - out_i (+ u_i) >= g_i; rows n..2n-1: out_i <= idle_i.
        # Column y_ij: +1 in row j, -1 in row i, +1 in row n + i (rows ascending, as HiGHS stores them);
        # column u_i: +1 in row i.
        first_is_j = J < I
        index = np.stack([np.minimum(I, J), np.maximum(I, J), n + I], axis=1).ravel()
        value = np.stack([np.where(first_is_j, 1.0, -1.0), np.where(first_is_j, -1.0, 1.0), np.ones(nv)],
                         axis=1).ravel()
        return _Program(
            idle=idle, I=I, J=J, c=c,
            index=np.concatenate([index, short]),
            value=np.concatenate([value, np.ones(ns)]),
            count=np.concatenate([np.full(nv, 3), np.ones(ns, np.int64)]),
            lb=np.concatenate([target - supply, np.full(n, -np.inf)]).astype(np.float64),
            ub=np.concatenate([np.full(n, np.inf), idle]).astype(np.float64),
        )

    def __getstate__(self) -> dict:
        # A HiGHS object does not pickle (a policy travels to Ray workers); each process makes its own.
        return {k: v for k, v in self.__dict__.items() if k != "_highs"}

    def _solver(self) -> highspy.Highs:
        h = self.__dict__.get("_highs")
        if h is None:
            h = highspy.Highs()
            h.setOptionValue("output_flag", False)
            h.setOptionValue("threads", 1)  # the simulator owns the cores; one decision is one small program
            h.setOptionValue("presolve", "on" if self.presolve else "off")
            self._highs = h
        return h

    def _highs_solve(self, progs: list[_Program], integral: bool):
        """(status, parts): status 0 optimal, 1 stopped by the time limit, 2 anything else; parts are the
        blocks' solutions, or None without one."""
        col0 = np.cumsum([0] + [p.size for p in progs])
        inf = highspy.kHighsInf
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = int(col0[-1]), 2 * self.n * len(progs)
        lp.col_cost_ = np.concatenate([p.c for p in progs])
        lp.col_lower_ = np.zeros(lp.num_col_)
        lp.col_upper_ = np.full(lp.num_col_, inf)
        lp.row_lower_ = np.maximum(np.concatenate([p.lb for p in progs]), -inf)
        lp.row_upper_ = np.minimum(np.concatenate([p.ub for p in progs]), inf)
        # Block q's rows follow the q blocks before it.
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.concatenate([[0], np.cumsum(np.concatenate([p.count for p in progs]))])
        lp.a_matrix_.index_ = np.concatenate([p.index + 2 * self.n * q for q, p in enumerate(progs)])
        lp.a_matrix_.value_ = np.concatenate([p.value for p in progs])
        if integral:
            lp.integrality_ = [highspy.HighsVarType.kInteger] * lp.num_col_
        h = self._solver()
        h.passModel(lp)  # replaces the previous decision's model, basis and solution
        if self.time_limit_s is not None:
            # HiGHS checks its time limit against the object's run time summed over all its runs, so each
            # solve's limit starts from where that clock stands.
            h.setOptionValue("time_limit", h.getRunTime() + float(self.time_limit_s))
        h.run()
        model = h.getModelStatus()
        status = (0 if model == highspy.HighsModelStatus.kOptimal
                  else 1 if model == highspy.HighsModelStatus.kTimeLimit else 2)
        if h.getInfo().primal_solution_status != highspy.SolutionStatus.kSolutionStatusFeasible:
            return status, None
        x = np.asarray(h.getSolution().col_value)
        return status, [x[col0[q]:col0[q + 1]] for q in range(len(progs))]

    def _solve(self, blocks: list[tuple[int, _Program]], y: np.ndarray) -> None:
        status, parts = self._highs_solve([p for _, p in blocks], integral=False)
        for q, (b, prog) in enumerate(blocks):
            st, x = status, None if parts is None else parts[q]
            if x is not None and np.abs(x - np.rint(x)).max() > 1e-6:
                self.counts["integral_resolves"] += 1
                st, again = self._highs_solve([prog], integral=True)
                x = None if again is None else again[0]
            if x is None or st not in (0, 1):
                self.counts["failed"] += 1
                continue
            x = np.rint(x).astype(np.int64)
            yb = np.zeros((self.n, self.n), np.int64)
            np.add.at(yb, (prog.I, prog.J), np.maximum(x[: prog.nv], 0))
            if (yb.sum(axis=1) > prog.idle).any():  # only possible from a point cut short by the time limit
                self.counts["failed"] += 1
                continue
            self.counts["time_limit" if st == 1 else "solved"] += 1
            if x[prog.nv:].any():
                self.counts["shortfall"] += 1
            y[b] = yb
