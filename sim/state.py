"""The state of a batch of episodes of :mod:`sim.core`: its arrays, their layout, and allocating them.

The kernels of :mod:`sim.core` advance it; :mod:`sim.episode` reports and checks it. See the
core's module docstring for what each part means (the FCFS lists, the ring of vehicles due,
patience and own trip times).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Net(NamedTuple):
    """What every episode of a batch shares."""

    tt: np.ndarray  # (n, n) int64, t_ij
    dist: np.ndarray  # (n, n) float64, d_ij
    horizon: int  # T, steps per episode
    interval: int  # Delta, steps between decisions
    mask: int  # R - 1, R the ring size (a power of two > t_max)
    qweight: np.ndarray  # (n,) float64 weights w_i of a weighted queue sum_i w_i p_i, or (0,): none kept


# The per-passenger state of the Batch. Rows of ``ab`` (B, 4, cap): the deadlines d < T ascending,
# the passenger of each, passenger k's state (0 waiting or not arrived, s + 1 / -(s + 1): matched / left at s),
# and passenger k's own trip time in steps (read only with AB_OWN).
DEADLINE, WHO, GONE, TRIP = 0, 1, 2, 3
# Columns of ``ab_count`` (B, 7 + n): the next deadline, the number of deadlines, the total wait of those
# who left (arrival to leaving), how many left in the last interval, 1 if the passengers have a patience,
# 1 if GONE is kept without deadlines (time bins), 1 if the passengers ride their own trip times (TRIP);
# then, from AB_NODE, how many left from each origin i.
AB_NEXT, AB_LEN, AB_WAIT, AB_LAST, AB_ON, AB_KEEP, AB_OWN, AB_NODE = 0, 1, 2, 3, 4, 5, 6, 7


class Batch(NamedTuple):
    """State of B episodes (leading axis b); see the module docstring."""

    t: np.ndarray  # (B,) current step: the decision step while not done, T when done
    done: np.ndarray  # (B,) bool
    v: np.ndarray  # (B, n) idle vehicles
    qlen: np.ndarray  # (B, n) p_i, passengers waiting at node i
    head: np.ndarray  # (B, n) first waiting passenger of node i (index k into ev_*), if qlen > 0
    last: np.ndarray  # (B, n) last waiting passenger of node i, if qlen > 0
    nxt: np.ndarray  # (B, cap) int32 the passenger queued behind passenger k at its node
    ev_node: np.ndarray  # (B, cap) int32 origin of the k-th passenger in arrival order
    ev_time: np.ndarray  # (B, cap) int32 its arrival step
    ev_dest: np.ndarray  # (B, cap) int32 its destination
    ev_ptr: np.ndarray  # (B,) next passenger to arrive
    n_pass: np.ndarray  # (B,) passengers of the episode
    due: np.ndarray  # (B, R, n) int32 vehicles arriving at node j at step s (slot s mod R)
    due_bits: np.ndarray  # (B, R, W) uint64: bit j of word j // 64 set iff due[b, slot, j] may be > 0
    in_transit: np.ndarray  # (B, n) vehicles on their way to node j (occupied or empty)
    x_count: np.ndarray  # (B, n, n) passenger trips started i -> j
    y_count: np.ndarray  # (B, n, n) rebalancing trips started i -> j
    waiting: np.ndarray  # (B,) sum_i p_i
    served: np.ndarray  # (B,)
    wait_served: np.ndarray  # (B,) total wait (s) of matched passengers
    area: np.ndarray  # (B,) sum of q[s] over recorded steps
    area_steps: np.ndarray  # (B,) steps recorded so far
    last_area: np.ndarray  # (B,) sum of q over the last completed interval
    last_steps: np.ndarray  # (B,) its number of steps
    warea: np.ndarray  # (B,) float64 sum over recorded steps of sum_i w_i q_i[s] (with Net.qweight)
    last_warea: np.ndarray  # (B,) float64 the same over the last completed interval
    last_evmt: np.ndarray  # (B,) float64 EVMT of the last decision
    last_trips: np.ndarray  # (B,) rebalancing trips of the last decision
    evmt: np.ndarray  # (B,) float64 running EVMT
    samples_p: np.ndarray  # (B, D, n) int32 p_i at each decision
    samples_v: np.ndarray  # (B, D, n) int32 v_i at each decision
    # Patience and own trip times, in two arrays: every array of the state costs reference-count updates
    # at each decision, so fewer arrays mean a faster episode. Rows and columns: DEADLINE ... and AB_NEXT ... above.
    ab: np.ndarray  # (B, 4, cap) int32: deadlines d < T ascending, whose, passenger k's state, its trip time
    ab_count: np.ndarray  # (B, 7 + n) int64: next deadline, deadlines, flags, waits and counts of those who left


def ring_size(max_travel_time: int) -> int:
    """The smallest power of two above t_max."""
    return 1 << int(max_travel_time).bit_length()


def state_bytes(batch_size: int, n: int, ring: int, decisions: int, capacity: int) -> int:
    """The bytes :func:`allocate` takes for these sizes, computed without allocating (the stages' memory check)."""
    words = (n + 63) // 64
    per_episode = (8 + 1 + 4 * n * 8 + 4 * capacity * 4 + 2 * 8 + ring * n * 4 + ring * words * 8 + n * 8
                   + 2 * n * n * 8 + 12 * 8 + 2 * decisions * n * 4 + 4 * capacity * 4 + (AB_NODE + n) * 8)
    return batch_size * per_episode


def allocate(batch_size: int, n: int, ring: int, decisions: int, capacity: int) -> Batch:
    B = batch_size
    i64 = np.int64
    return Batch(
        t=np.zeros(B, i64), done=np.ones(B, np.bool_), v=np.zeros((B, n), i64),
        qlen=np.zeros((B, n), i64), head=np.zeros((B, n), i64), last=np.zeros((B, n), i64),
        nxt=np.zeros((B, capacity), np.int32), ev_node=np.zeros((B, capacity), np.int32),
        ev_time=np.zeros((B, capacity), np.int32), ev_dest=np.zeros((B, capacity), np.int32),
        ev_ptr=np.zeros(B, i64), n_pass=np.zeros(B, i64), due=np.zeros((B, ring, n), np.int32),
        due_bits=np.zeros((B, ring, (n + 63) // 64), np.uint64),
        in_transit=np.zeros((B, n), i64), x_count=np.zeros((B, n, n), i64), y_count=np.zeros((B, n, n), i64),
        waiting=np.zeros(B, i64), served=np.zeros(B, i64), wait_served=np.zeros(B, i64),
        area=np.zeros(B, i64), area_steps=np.zeros(B, i64), last_area=np.zeros(B, i64),
        last_steps=np.zeros(B, i64), warea=np.zeros(B), last_warea=np.zeros(B), last_evmt=np.zeros(B), last_trips=np.zeros(B, i64), evmt=np.zeros(B),
        samples_p=np.zeros((B, decisions, n), np.int32), samples_v=np.zeros((B, decisions, n), np.int32),
        ab=np.zeros((B, 4, capacity), np.int32), ab_count=np.zeros((B, AB_NODE + n), i64),
    )
