"""Exact discretisation of a loop's network over a step with its inputs held.

Between switches (pump, valves, the heating/cooling resistances, a contact's conductance,
the Peltier plate's slew limit) the network is linear and time-invariant. Over a step of
length ``h`` its augmented state ``z`` (node temperatures, the plate, the plate's target,
the step's energy integrals, a constant 1) moves exactly as ``z(h) = expm(h M) z(0)``.

Patches are alike, so the branches of one length in one state (untouched, and all open or
all closed) are identical *units*: their blocks of ``M`` are the same, they couple to each
other only through the hub (tank, tubes, plate, energy integrals), and the hub sees only
their sum. A group of ``k`` units is therefore stepped through two states of one unit's
size: its sum ``B`` and the common forced response ``Z`` (started at 0), with every unit
then ``b_i(h) = expm(h F) b_i(0) + Z(h)``. The matrix exponential is taken of this reduced
system, whose size depends on the number of groups, not of patches, and it depends on the
valve mask only through how many branches of each length are open: it is cached by that.
A touched branch is a group of its own.

Steps are whole numbers of a quantum. A state's matrices are built once, for one quantum,
doubled by squaring, and composed for any other length (a product of the powers of two
its number of quanta is made of), so that the uneven intervals of a real-time run cost a
few matrix products, not a matrix exponential each.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable, Hashable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

CACHE_BYTES = 32 * 2**20
"""Memory the cached step matrices may take (least recently used go first)."""


@dataclass(frozen=True)
class Units:
    """One group of identical units in the reduced system; ``nodes[i]`` are unit i's node
    indices (its pipes in flow order, then its covers)."""

    nodes: np.ndarray  # (k, unit size), int
    slot: int  # where the group's first state sits in the reduced vector
    summed: bool  # the slots hold the group's sum B then the response Z; else one unit's own state


@dataclass(frozen=True)
class StepMatrices:
    """A cached step: the reduced system's transition matrix and each summed group's
    per-unit one, for the groups' layout it was built for."""

    reduced: np.ndarray
    per_unit: tuple[np.ndarray | None, ...]

    @property
    def nbytes(self) -> int:
        return self.reduced.nbytes + sum(m.nbytes for m in self.per_unit if m is not None)


@dataclass(frozen=True)
class Layout:
    """Where everything sits in the reduced vector for one step's groups."""

    hub: np.ndarray  # augmented-state indices of the hub, in reduced order
    groups: tuple[Units, ...]
    size: int
    # the states the reduced vector carries as they are (the hub's and every unsummed unit's):
    # their augmented indices, and their slots, for one fancy index each way
    direct_nodes: np.ndarray
    direct_slots: np.ndarray
    summed: tuple[int, ...]  # the groups carried as a sum and a response, by position


def reduced_layout(hub: np.ndarray, groups: list[np.ndarray]) -> Layout:
    """The reduced vector for the hub's augmented indices and the unit groups (each
    ``(k, unit size)`` node indices)."""
    slot = len(hub)
    placed = []
    for nodes in groups:
        if len(nodes) >= 3:  # a sum and a response take two units' room: worth it from three
            placed.append(Units(nodes, slot, True))
            slot += 2 * nodes.shape[1]
            continue
        for unit in nodes:
            placed.append(Units(unit[None, :], slot, False))
            slot += nodes.shape[1]
    direct = [g for g in placed if not g.summed]
    nodes_out = np.concatenate([hub, *(g.nodes[0] for g in direct)]).astype(int)
    slots = np.concatenate([np.arange(len(hub)), *(g.slot + np.arange(g.nodes.shape[1]) for g in direct)]).astype(int)
    return Layout(hub, tuple(placed), slot, nodes_out, slots, tuple(i for i, g in enumerate(placed) if g.summed))


def reduce(m: sp.csr_matrix, layout: Layout) -> tuple[np.ndarray, list[np.ndarray]]:
    """The reduced system matrix of the augmented matrix ``m`` for ``layout``, and each
    group's unit block (one unit's own rows and columns)."""
    h = layout.hub
    nh = len(h)
    reps = [g.nodes[0] for g in layout.groups]
    rows = m[np.concatenate([h, *reps])].toarray()  # only the rows the reduced system reads
    out = np.zeros((layout.size, layout.size))
    out[:nh, :nh] = rows[:nh][:, h]
    own_blocks = []
    start = nh
    for g, rep in zip(layout.groups, reps):
        w = len(rep)
        unit_rows = rows[start:start + w]
        start += w
        to_hub = unit_rows[:, h]
        own = unit_rows[:, rep]
        own_blocks.append(own)
        s = g.slot
        out[:nh, s:s + w] = rows[:nh][:, rep]  # the hub sees the group's sum (or the one unit)
        out[s:s + w, :nh] = to_hub * len(g.nodes)
        out[s:s + w, s:s + w] = own
        if g.summed:
            out[s + w:s + 2 * w, :nh] = to_hub  # Z: one unit's response to the hub, from 0
            out[s + w:s + 2 * w, s + w:s + 2 * w] = own
    return out, own_blocks


def step_matrices(m: sp.csr_matrix, layout: Layout, h: float) -> StepMatrices:
    """Transition matrices over ``h`` of ``m`` reduced to ``layout``."""
    reduced, own = reduce(m, layout)
    per_unit = tuple(sla.expm(h * block) if g.summed else None for g, block in zip(layout.groups, own))
    return StepMatrices(sla.expm(h * reduced), per_unit)


def advance(z: np.ndarray, layout: Layout, step: StepMatrices) -> np.ndarray:
    """The augmented state ``z`` one step on (a new array; units' nodes updated in place of
    the copy, the hub's entries from the reduced system)."""
    r = np.zeros(layout.size)
    r[layout.direct_slots] = z[layout.direct_nodes]
    for i in layout.summed:
        g = layout.groups[i]
        r[g.slot:g.slot + g.nodes.shape[1]] = z[g.nodes].sum(axis=0)  # the response Z starts at 0
    r = step.reduced @ r
    out = z.copy()
    out[layout.direct_nodes] = r[layout.direct_slots]
    for i in layout.summed:
        g, per_unit, w = layout.groups[i], step.per_unit[i], layout.groups[i].nodes.shape[1]
        assert per_unit is not None  # built for every summed group
        out[g.nodes] = z[g.nodes] @ per_unit.T + r[g.slot + w:g.slot + 2 * w]
    return out


EMPTY = StepMatrices(np.zeros((0, 0)), ())


def compose(a: StepMatrices, b: StepMatrices) -> StepMatrices:
    """The step ``a`` after ``b`` (of the same state: the matrices commute)."""
    return StepMatrices(a.reduced @ b.reduced,
                        tuple(None if x is None else x @ y for x, y in zip(a.per_unit, b.per_unit)))  # type: ignore[operator]


class Steps:
    """Step matrices by state and number of quanta (see the module's docstring)."""

    def __init__(self, quantum_s: float, budget_bytes: int = CACHE_BYTES) -> None:
        self.quantum_s = quantum_s
        self.cache = StepCache(budget_bytes)
        self.builds = 0  # matrix exponentials taken

    def get(self, state: Hashable, count: int, build: Callable[[float], StepMatrices]) -> StepMatrices:
        """The step of ``count`` quanta in ``state``; ``build(h)`` makes one of ``h`` seconds."""
        found = self.cache.get((state, count))
        if found is not None:
            return found
        if (state, "power", 0) not in self.cache and (state, "first") not in self.cache:
            # a state's first step is built at its own length (a simulated clock's steps are
            # all alike); only a second length starts the powers of two
            self.builds += 1
            found = build(count * self.quantum_s)
            self.cache.put((state, count), found)
            self.cache.put((state, "first"), EMPTY)
            return found
        result: StepMatrices | None = None
        bit, rest = 0, count
        while rest:
            if rest & 1:
                power = self._power(state, bit, build)
                result = power if result is None else compose(result, power)
            rest >>= 1
            bit += 1
        assert result is not None, "a step of no quanta"
        self.cache.put((state, count), result)
        return result

    def _power(self, state: Hashable, bit: int, build: Callable[[float], StepMatrices]) -> StepMatrices:
        key = (state, "power", bit)
        found = self.cache.get(key)
        if found is None:
            if bit == 0:
                self.builds += 1
                found = build(self.quantum_s)
            else:
                half = self._power(state, bit - 1, build)
                found = compose(half, half)
            self.cache.put(key, found)
        return found


class StepCache:
    """Step matrices by key, least recently used dropped beyond :data:`CACHE_BYTES`."""

    def __init__(self, budget_bytes: int = CACHE_BYTES) -> None:
        self.budget = budget_bytes
        self._entries: OrderedDict[Hashable, StepMatrices] = OrderedDict()
        self._bytes = 0

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def get(self, key: Hashable) -> StepMatrices | None:
        found = self._entries.get(key)
        if found is not None:
            self._entries.move_to_end(key)
        return found

    def put(self, key: Hashable, value: StepMatrices) -> None:
        self._entries[key] = value
        self._bytes += value.nbytes
        while self._bytes > self.budget and len(self._entries) > 1:
            _, old = self._entries.popitem(last=False)
            self._bytes -= old.nbytes
